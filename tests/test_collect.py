"""`lerobot-bgr collect`: dataset round trip, determinism, and resume after a hard kill."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets import LeRobotDataset

ENV = os.environ | {"OMP_NUM_THREADS": "1"}


def collect_cmd(root: Path, episodes: int, workers: int = 2, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "lerobot_bgr.cli",
        "collect",
        "--env",
        "bgr_point",
        "--episodes",
        str(episodes),
        "--root",
        str(root),
        "--repo-id",
        "local/point",
        "--workers",
        str(workers),
        *extra,
    ]


def states(root: Path) -> np.ndarray:
    ds = LeRobotDataset("local/point", root=root)
    return np.stack([ds.hf_dataset[i]["observation.state"] for i in range(len(ds))])


def test_collect_round_trip_with_video(tmp_path):
    root = tmp_path / "demos"
    res = subprocess.run(
        collect_cmd(root, 3, 2, "--obs-type", "pixels_state", "--image-size", "32"),
        capture_output=True,
        text=True,
        timeout=600,
        env=ENV,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert "libtorchcodec" not in res.stderr  # no decoder-probe traceback per recorded demo
    ds = LeRobotDataset("local/point", root=root)
    assert ds.meta.total_episodes == 3 and ds.meta.info.codebase_version == "v3.0"
    assert set(ds.meta.video_keys) == {"observation.images.top"}
    lengths = list(ds.meta.episodes["length"])
    assert len(ds) == sum(lengths) and all(20 <= n <= 40 for n in lengths)  # 0.8 at 0.03 per step
    frame = ds[len(ds) - 1]  # decodes a video frame
    assert frame["observation.images.top"].shape == (3, 32, 32) and frame["observation.images.top"].max() > 0.5
    assert json.loads((root / "meta" / "bgr_collect.json").read_text())["seeds"] == [0, 1, 2]
    assert not (tmp_path / "demos.shards").exists()


def test_killed_collection_resumes_without_loss_or_duplicates(tmp_path):
    reference = tmp_path / "reference"
    assert subprocess.run(collect_cmd(reference, 6), capture_output=True, env=ENV, timeout=600).returncode == 0

    root = tmp_path / "demos"
    proc = subprocess.Popen(
        collect_cmd(root, 6), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV, start_new_session=True
    )
    shards = tmp_path / "demos.shards"
    deadline = time.time() + 300
    while time.time() < deadline and len(list(shards.glob("seed-*/meta/episodes"))) < 2:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = sorted(p.parent.parent.name for p in shards.glob("seed-*/meta/episodes"))
    assert finished and not (root / "meta" / "bgr_collect.json").exists()

    res = subprocess.run(collect_cmd(root, 6), capture_output=True, text=True, timeout=600, env=ENV)
    assert res.returncode == 0, res.stderr[-3000:]
    manifest = json.loads((root / "meta" / "bgr_collect.json").read_text())
    assert manifest["seeds"] == [0, 1, 2, 3, 4, 5]  # each seed once, in order
    torch.testing.assert_close(torch.from_numpy(states(root)), torch.from_numpy(states(reference)))
    again = subprocess.run(collect_cmd(root, 6), capture_output=True, text=True, timeout=600, env=ENV)
    assert again.returncode == 0 and "nothing to do" in again.stdout


def test_bad_arguments(tmp_path):
    cmd = collect_cmd(tmp_path / "a", 2)
    cmd[cmd.index("bgr_point")] = "nope"
    bad_env = subprocess.run(cmd, capture_output=True, text=True, env=ENV)
    assert bad_env.returncode != 0 and "invalid choice: 'nope'" in bad_env.stderr
    from lerobot_bgr_envs.point import PointGoalsEnv

    with pytest.raises(ValueError, match="unknown task variant 'hard'"):
        PointGoalsEnv(task="hard")
