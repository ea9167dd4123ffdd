"""Recording scripted-expert demos into a LeRobotDataset v3 (expert-only data, failed demos rejected)."""

from __future__ import annotations

import contextlib
import functools
import logging
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
from lerobot.datasets import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE, REWARD
from tqdm import tqdm


@functools.cache
def video_backend() -> str:
    """LeRobot's video decoder, chosen once and quietly.

    Where torchcodec is installed but cannot load (no FFmpeg shared libraries, as on this project's CPU machine),
    LeRobot logs a ~100-line traceback every time it opens a dataset without a backend: once per recorded demo.
    """
    try:
        import torchcodec  # noqa: F401

        return "torchcodec"
    except (ImportError, OSError, RuntimeError):
        return "pyav"


@contextlib.contextmanager
def quiet_backend_probe():
    """For LeRobot tools that open datasets themselves (``merge_datasets``): where torchcodec cannot load, LeRobot's
    own probe falls back to pyav — the backend :func:`video_backend` picks — after logging that traceback; inside
    this block that one logger (``lerobot.utils.import_utils``) shows errors only. Elsewhere nothing changes."""
    logger = logging.getLogger("lerobot.utils.import_utils")
    if video_backend() != "pyav":
        yield
        return
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


REWARD_FEATURE = {"dtype": "float32", "shape": (1,), "names": None}


def dataset_features(
    observation_space,
    action_dim: int,
    use_videos: bool = True,
    action_names: list[str] | None = None,
    reward: bool = False,
) -> dict:
    """LeRobot dataset features for an env with ``agent_pos`` / ``environment_state`` / ``pixels`` obs.
    ``action_names`` (one per action dim) tell a reader which dim is what, e.g. where the gripper is.
    ``reward`` adds ``next.reward`` (LeRobot's column for it: 1 on the step that succeeded), which a dataset that
    holds failed episodes needs so a reader can tell them apart."""
    if action_names is not None and len(action_names) != action_dim:
        raise ValueError(f"{len(action_names)} action names for {action_dim}-D actions")
    feats = {
        OBS_STATE: {"dtype": "float32", "shape": observation_space["agent_pos"].shape, "names": None},
        ACTION: {"dtype": "float32", "shape": (action_dim,), "names": action_names},
    }
    if reward:
        feats[REWARD] = dict(REWARD_FEATURE)
    if "environment_state" in observation_space.spaces:
        feats[OBS_ENV_STATE] = {
            "dtype": "float32",
            "shape": observation_space["environment_state"].shape,
            "names": None,
        }
    if "pixels" in observation_space.spaces:
        for cam, space in observation_space["pixels"].spaces.items():
            feats[f"{OBS_IMAGES}.{cam}"] = {
                "dtype": "video" if use_videos else "image",
                "shape": space.shape,
                "names": ["height", "width", "channel"],
            }
    return feats


def obs_to_frame(obs: dict) -> dict:
    frame = {OBS_STATE: np.asarray(obs["agent_pos"], np.float32)}
    if "environment_state" in obs:
        frame[OBS_ENV_STATE] = np.asarray(obs["environment_state"], np.float32)
    for cam, img in obs.get("pixels", {}).items():
        frame[f"{OBS_IMAGES}.{cam}"] = img
    return frame


def record_demos(
    make_env: Callable[[], object],
    make_expert: Callable[[object, np.random.Generator], object],
    root: Path,
    repo_id: str,
    seeds: Iterable[int],
    *,
    fps: int | None = None,
    max_steps: int = 400,
    max_length: int | None = None,
    use_videos: bool = True,
    task: str | None = None,
    progress: bool = True,
    close_env: bool = True,
) -> tuple[LeRobotDataset, dict]:
    """One episode per seed; episodes that fail or take longer than ``max_length`` are rejected.

    ``fps`` defaults to the env's control rate (``metadata["render_fps"]``). Returns the finalised dataset and
    ``{"kept": [...seeds], "rejected": [...seeds]}``. ``close_env=False`` leaves
    the env open for the caller to reuse (building a robosuite env costs seconds).
    """
    env = make_env()
    fps = fps or int(env.metadata.get("render_fps", 20))  # the env's control rate
    # an env that relabels its actions (e.g. joint positions reached) declares their space as label_space
    labels = getattr(env, "label_space", env.action_space)
    features = dataset_features(env.observation_space, labels.shape[0], use_videos, getattr(env, "action_names", None))
    ds = LeRobotDataset.create(
        repo_id, fps=fps, features=features, root=root, use_videos=use_videos, video_backend=video_backend()
    )
    kept, rejected = [], []
    task = task or getattr(env, "task_description", "task")
    for seed in tqdm(list(seeds), desc="demos", disable=not progress):
        obs, _ = env.reset(seed=seed)
        expert = make_expert(env, np.random.default_rng(seed))
        frames, success = [], False
        for _ in range(max_steps):
            action = expert.act()
            frames.append(obs_to_frame(obs) | {ACTION: action, "task": task})
            obs, _, terminated, truncated, info = env.step(action)
            if labels is not env.action_space:
                frames[-1][ACTION] = env.action_label
            if info["is_success"]:
                success = True
                break
            if terminated or truncated:
                break
        if not success or (max_length is not None and len(frames) > max_length):
            rejected.append(seed)
            continue
        for f in frames:
            ds.add_frame(f)
        ds.save_episode()
        kept.append(seed)
    ds.finalize()
    if close_env:
        env.close()
    return ds, {"kept": kept, "rejected": rejected}


def write_episodes(
    episodes: Iterable[list[dict]], root: Path, repo_id: str, features: dict, *, fps: int, task: str
) -> LeRobotDataset:
    """A finalised LeRobotDataset v3 with one episode per list of frames (as :func:`obs_to_frame` plus the action
    and, with a reward feature, ``next.reward``): recorded rollouts of a policy, successful or not."""
    videos = any(f["dtype"] == "video" for f in features.values())
    ds = LeRobotDataset.create(
        repo_id, fps=fps, features=features, root=root, use_videos=videos, video_backend=video_backend()
    )
    count = 0
    for frames in episodes:
        if not frames:
            continue
        for f in frames:
            ds.add_frame(f | {"task": task})
        ds.save_episode()
        count += 1
    if count == 0:
        raise ValueError("no non-empty episode to write")
    ds.finalize()
    return ds
