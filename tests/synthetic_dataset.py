"""A small LeRobotDataset v3 made on the spot, whose camera image shows task progress."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.datasets import LeRobotDataset

IMAGE_KEY = "observation.images.cam"


def progress_image(progress: float, size: int, rng: np.random.Generator) -> np.ndarray:
    """A bright 8-px square that slides left to right as progress goes 0 -> 1, on a noisy background."""
    img = rng.integers(0, 40, (size, size, 3), dtype=np.uint8)
    x = int(round(progress * (size - 8)))
    img[size // 2 - 4 : size // 2 + 4, x : x + 8] = 230
    return img


def make_progress_dataset(
    root: Path,
    *,
    num_episodes: int = 6,
    lengths: tuple[int, int] = (20, 36),
    image_size: int = 32,
    with_images: bool = True,
    seed: int = 0,
    repo_id: str = "local/bgr_progress",
    tasks: tuple[str, ...] = ("slide the square",),
) -> LeRobotDataset:
    """Episodes of varied length; ``observation.environment_state`` also encodes progress (for state heads),
    ``observation.state`` is noise, so an image head must read the picture."""
    rng = np.random.default_rng(seed)
    features = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
        "observation.environment_state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    if with_images:
        features[IMAGE_KEY] = {
            "dtype": "video",
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channel"],
        }
    ds = LeRobotDataset.create(repo_id, fps=20, features=features, root=root, use_videos=with_images)
    for ep in range(num_episodes):
        n = int(rng.integers(lengths[0], lengths[1] + 1))
        for t in range(n):
            x = t / (n - 1)
            frame = {
                "observation.state": rng.normal(size=4).astype(np.float32),
                "observation.environment_state": np.array([x, 1 - x], dtype=np.float32)
                + rng.normal(scale=0.01, size=2).astype(np.float32),
                "action": rng.normal(size=2).astype(np.float32),
                "task": tasks[ep % len(tasks)],
            }
            if with_images:
                frame[IMAGE_KEY] = progress_image(x, image_size, rng)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return ds
