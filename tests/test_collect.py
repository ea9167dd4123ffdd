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
        "lerobot_bgr_tools.cli",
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
    assert "Map:" not in res.stderr  # no HF datasets bar per saved episode: the collection's own bar only
    ds = LeRobotDataset("local/point", root=root)
    assert ds.meta.total_episodes == 3 and ds.meta.info.codebase_version == "v3.0"
    assert set(ds.meta.video_keys) == {"observation.images.top"}
    lengths = list(ds.meta.episodes["length"])
    assert len(ds) == sum(lengths) and all(20 <= n <= 40 for n in lengths)  # 0.8 at 0.03 per step
    frame = ds[len(ds) - 1]  # decodes a video frame
    assert frame["observation.images.top"].shape == (3, 32, 32) and frame["observation.images.top"].max() > 0.5
    assert json.loads((root / "meta" / "bgr_collect.json").read_text())["seeds"] == [0, 1, 2]
    assert not (tmp_path / "demos.shards").exists()


PIXELS = ("--obs-type", "pixels_state", "--image-size", "32")


def frames(root: Path) -> torch.Tensor:
    """Every decoded camera frame, in dataset order."""
    ds = LeRobotDataset("local/point", root=root)
    return torch.stack([ds[i]["observation.images.top"] for i in range(len(ds))])


def same_dataset(root: Path, reference: Path) -> None:
    """The same rows, decoded frames and metadata as an uninterrupted collection."""
    torch.testing.assert_close(torch.from_numpy(states(root)), torch.from_numpy(states(reference)))
    ds, ref = (LeRobotDataset("local/point", root=r).meta for r in (root, reference))
    if ref.video_keys:
        torch.testing.assert_close(frames(root), frames(reference), atol=0, rtol=0)
    assert ds.info == ref.info
    assert list(ds.episodes["length"]) == list(ref.episodes["length"])
    for key, stats in ref.stats.items():
        for name, value in stats.items():
            np.testing.assert_allclose(ds.stats[key][name], value, rtol=1e-6, atol=1e-8, err_msg=f"{key}/{name}")


def test_killed_collection_resumes_without_loss_or_duplicates(tmp_path):
    reference = tmp_path / "reference"
    res = subprocess.run(collect_cmd(reference, 6, 2, *PIXELS), capture_output=True, env=ENV, timeout=600)
    assert res.returncode == 0

    root = tmp_path / "demos"
    proc = subprocess.Popen(
        collect_cmd(root, 6, 2, *PIXELS), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV,
        start_new_session=True,
    )  # fmt: skip
    shards = tmp_path / "demos.shards"
    deadline = time.time() + 300
    while time.time() < deadline and len(list(shards.glob("seed-*/meta/episodes"))) < 2:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = sorted(p.parent.parent.name for p in shards.glob("seed-*/meta/episodes"))
    assert finished and not (root / "meta" / "bgr_collect.json").exists()

    res = subprocess.run(collect_cmd(root, 6, 2, *PIXELS), capture_output=True, text=True, timeout=600, env=ENV)
    assert res.returncode == 0, res.stderr[-3000:]
    manifest = json.loads((root / "meta" / "bgr_collect.json").read_text())
    assert manifest["seeds"] == [0, 1, 2, 3, 4, 5]  # each seed once, in order
    same_dataset(root, reference)
    again = subprocess.run(collect_cmd(root, 6, 2, *PIXELS), capture_output=True, text=True, timeout=600, env=ENV)
    assert again.returncode == 0 and "nothing to do" in again.stdout


def test_bad_arguments(tmp_path):
    cmd = collect_cmd(tmp_path / "a", 2)
    cmd[cmd.index("bgr_point")] = "nope"
    bad_env = subprocess.run(cmd, capture_output=True, text=True, env=ENV)
    assert bad_env.returncode != 0 and "invalid choice: 'nope'" in bad_env.stderr
    from lerobot_bgr_envs.point import PointGoalsEnv

    with pytest.raises(ValueError, match="unknown task variant 'hard'"):
        PointGoalsEnv(task="hard")


def run_collect(root: Path, episodes: int, *extra: str, workers: int = 1):
    return subprocess.run(
        collect_cmd(root, episodes, workers, *extra), capture_output=True, text=True, env=ENV, timeout=600
    )


def test_root_is_checked_before_the_first_episode(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    res = run_collect(empty, 2)
    assert res.returncode == 0, res.stderr[-2000:]  # an existing empty directory is fine
    assert LeRobotDataset("local/point", root=empty).meta.total_episodes == 2
    afile = tmp_path / "afile"
    afile.write_text("x")
    res = run_collect(afile, 2)
    assert res.returncode != 0 and "is a file" in res.stderr and not (tmp_path / "afile.shards").exists()
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    res = run_collect(other, 2)
    assert res.returncode != 0 and "is not a collection of ours" in res.stderr
    assert (other / "notes.txt").read_text() == "mine"


def test_a_rerun_with_other_options_is_refused_naming_them(tmp_path):
    root = tmp_path / "demos"
    assert run_collect(root, 2, "--keep-shards").returncode == 0
    res = run_collect(root, 2, "--seed", "5")
    assert res.returncode != 0 and "--seed: 0 there, 5 now" in res.stderr
    res = run_collect(root, 2, "--obs-type", "pixels_state")
    assert res.returncode != 0 and "--obs-type: 'state' there, 'pixels_state' now" in res.stderr
    (root / "meta" / "bgr_collect.json").unlink()  # now an unfinished collection: its shards say how it was made
    res = run_collect(root, 2, "--repo-id", "local/other")
    assert res.returncode != 0 and "unfinished collection made with other options" in res.stderr


def test_an_interrupted_aggregation_is_redone(tmp_path):
    reference = tmp_path / "reference"
    assert run_collect(reference, 3, *PIXELS).returncode == 0
    root = tmp_path / "demos"
    assert run_collect(root, 3, "--keep-shards", *PIXELS).returncode == 0
    # what a kill during aggregation leaves: a partly written root without its manifest, all shards intact
    (root / "meta" / "bgr_collect.json").unlink()
    data = next((root / "data").rglob("*.parquet"))
    data.write_bytes(data.read_bytes()[:100])
    res = run_collect(root, 3, *PIXELS)
    assert res.returncode == 0, res.stderr[-2000:]
    same_dataset(root, reference)


def test_ctrl_c_stops_cleanly_and_keeps_finished_episodes(tmp_path):
    # 30 short episodes: the interrupted run still has most of them ahead when the SIGINT lands, also on a
    # loaded machine
    reference = tmp_path / "reference"
    assert run_collect(reference, 30, workers=2).returncode == 0
    root = tmp_path / "demos"
    # as from a terminal: SIGINT at its default disposition. A test run started in the background (`nohup ... &`)
    # inherits an ignored SIGINT, which stays ignored across exec, so Python would install no KeyboardInterrupt
    # handler in the collection and it would run to the end (seen: exit 0 after the interrupt)
    proc = subprocess.Popen(
        collect_cmd(root, 30, 2), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
        start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    shards = tmp_path / "demos.shards"
    deadline = time.time() + 300
    # interrupt after the first finished episode: waiting for more let a loaded machine finish all 12 first
    while time.time() < deadline and not list(shards.glob("seed-*/meta/episodes")):
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    t0 = time.time()
    _, err = proc.communicate(timeout=120)
    assert time.time() - t0 < 30 and proc.returncode != 0, (time.time() - t0, proc.returncode, err[-3000:])
    assert "stopped; rerun the same command to resume" in err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    logged = {json.loads(line)["seed"] for line in (shards / "attempts.jsonl").read_text().splitlines()}
    finished = {int(p.parent.parent.name.split("-")[1]) for p in shards.glob("seed-*/meta/episodes")}
    assert finished and finished <= logged  # every finished episode was logged, so the rerun keeps it
    res = run_collect(root, 30, workers=2)
    assert res.returncode == 0, res.stderr[-2000:]
    same_dataset(root, reference)


def test_a_read_only_root_is_refused_before_the_first_episode(tmp_path, monkeypatch):
    """What a read-only mount does to file creation (as root, permission bits alone cannot make one here)."""
    import tempfile

    from lerobot_bgr_tools import cli

    real_mkstemp = tempfile.mkstemp
    readonly = tmp_path / "mnt"
    readonly.mkdir()

    def mkstemp(*args, dir=None, **kwargs):
        if dir is not None and Path(dir).resolve().is_relative_to(readonly.resolve()):
            raise OSError(30, "Read-only file system", str(dir))
        return real_mkstemp(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    started = []
    import lerobot_bgr_tools.collect as collect

    monkeypatch.setattr(collect, "spawn_pool", lambda *a, **k: started.append(1))
    for root in (readonly, readonly / "new" / "demos"):
        with pytest.raises(SystemExit, match=f"{readonly} is not writable"):
            cli.main(["collect", "--env", "bgr_point", "--episodes", "2", "--root", str(root), "--repo-id", "local/p"])
    assert not started and not list(readonly.iterdir())


def test_lerobots_torchcodec_probe_is_quiet_only_inside_the_block(caplog):
    """merge_datasets opens datasets with LeRobot's default backend: where torchcodec cannot load, its probe logs a
    long traceback and falls back to pyav. quiet_backend_probe hides that one warning inside its block only."""
    import logging

    from lerobot.utils.import_utils import get_safe_default_video_backend

    from lerobot_bgr_envs.recording import quiet_backend_probe, video_backend

    name = "lerobot.utils.import_utils"
    before = logging.getLogger(name).level
    caplog.set_level(logging.WARNING, logger=name)
    with quiet_backend_probe():
        inside = get_safe_default_video_backend()
    quiet = [r for r in caplog.records if r.name == name]
    assert inside == video_backend() and quiet == []
    assert logging.getLogger(name).level == logging.WARNING  # restored (caplog had set it)
    outside = get_safe_default_video_backend()
    loud = [r for r in caplog.records if r.name == name]
    if outside == "pyav":  # torchcodec missing or (this machine) installed but unloadable: LeRobot says so
        assert loud and "torchcodec" in loud[0].getMessage()
    logging.getLogger(name).setLevel(before)


def test_a_writable_root_under_a_read_only_parent_is_refused_for_its_shards(tmp_path, monkeypatch):
    """The shards go next to --root: a root that takes files in a parent that does not is refused up front."""
    import tempfile

    from lerobot_bgr_tools import cli

    real_mkstemp = tempfile.mkstemp
    parent = tmp_path / "ro"
    root = parent / "demos"
    root.mkdir(parents=True)

    def mkstemp(*args, dir=None, **kwargs):
        if dir is not None and Path(dir).resolve() == parent.resolve():
            raise OSError(30, "Read-only file system", str(dir))
        return real_mkstemp(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    import lerobot_bgr_tools.collect as collect

    monkeypatch.setattr(collect, "spawn_pool", lambda *a, **k: pytest.fail("collection started"))
    with pytest.raises(SystemExit, match=rf"{parent} is not writable \(the shards go there\)"):
        cli.main(["collect", "--env", "bgr_point", "--episodes", "2", "--root", str(root), "--repo-id", "local/p"])
    assert sorted(p.name for p in parent.iterdir()) == ["demos"]


@pytest.mark.parametrize("root,task,match", [
    (".", "train", r"--root \. names no folder of its own"),
    ("demos", "trian", r"--task 'trian' is not a variant of bgr_point \(it has: train, test\)"),
])  # fmt: skip
def test_a_root_without_a_name_and_a_misspelt_task_are_refused_before_anything_is_written(
    tmp_path, monkeypatch, root, task, match
):
    from lerobot_bgr_tools import cli

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit, match=match):
        cli.main(["collect", "--env", "bgr_point", "--task", task, "--episodes", "2", "--root", root,
                  "--repo-id", "local/p"])  # fmt: skip
    assert not list(tmp_path.iterdir()) and not list(tmp_path.parent.glob("*.shards"))


# Ctrl-C at a named point of a collection, injected in a subprocess (not by signal timing): the first call of the
# named function raises KeyboardInterrupt, as a Ctrl-C would while it runs
_INJECT = {
    # while the pool shuts down after the last episode
    "pool_shutdown": (
        "import lerobot_bgr_tools.collect as c\n"
        "real = c.spawn_pool\n"
        "def spawn_pool(*a, **k):\n"
        "    pool = real(*a, **k)\n"
        "    shutdown, hit = pool.shutdown, []\n"
        "    def interrupted(*args, **kw):\n"
        "        if not hit:\n"
        "            hit.append(1)\n"
        "            raise KeyboardInterrupt\n"
        "        return shutdown(*args, **kw)\n"
        "    pool.shutdown = interrupted\n"
        "    return pool\n"
        "c.spawn_pool = spawn_pool\n"
    ),
    # while the shards are aggregated into the dataset
    "aggregation": (
        "import lerobot.datasets.aggregate as agg\n"
        "def aggregate_datasets(*a, **k):\n"
        "    raise KeyboardInterrupt\n"
        "agg.aggregate_datasets = aggregate_datasets\n"
    ),
}


@pytest.mark.parametrize("point", sorted(_INJECT))
def test_ctrl_c_at_every_point_after_the_episodes_stops_cleanly_and_the_rerun_resumes(tmp_path, point):
    reference = tmp_path / "reference"
    assert run_collect(reference, 4, workers=2).returncode == 0
    root = tmp_path / "demos"
    argv = collect_cmd(root, 4, 2)[3:]  # after "-m lerobot_bgr_tools.cli"
    code = _INJECT[point] + f"import sys\nfrom lerobot_bgr_tools.cli import main\nsys.exit(main({argv!r}))\n"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=300)
    assert res.returncode == 1, res.stderr[-3000:]
    assert "stopped; rerun the same command to resume (4 of 4 demos are kept" in res.stderr, res.stderr[-3000:]
    assert "Traceback" not in res.stderr and "KeyboardInterrupt" not in res.stderr
    assert not (root / "meta" / "bgr_collect.json").exists()  # no finished-looking dataset was left
    res = run_collect(root, 4, workers=2)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "aggregating 4 demos" in res.stdout  # nothing collected again: the 4 shards were kept
    same_dataset(root, reference)


def test_env_options_reach_the_env_and_tell_collections_apart(tmp_path):
    """``--env-option reset_posture=settled`` (SO-101): the demos start where the settled env resets; the option
    is part of what makes the dataset (a rerun without it is refused, naming it); bad keys and values are refused
    before any episode, naming what the env takes."""
    from lerobot_bgr_envs.so101 import SO101PickPlaceEnv

    def so101(root, *extra):
        cmd = collect_cmd(root, 1, 1, *extra)
        cmd[cmd.index("bgr_point")] = "bgr_so101"
        cmd[cmd.index("local/point")] = "local/so101"
        return subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)

    root = tmp_path / "settled"
    res = so101(root, "--env-option", "reset_posture=settled")
    assert res.returncode == 0, res.stderr[-2000:]
    manifest = json.loads((root / "meta" / "bgr_collect.json").read_text())
    assert manifest["env_options"] == {"reset_posture": "settled"}
    ds = LeRobotDataset("local/so101", root=root)
    first = np.asarray(ds.hf_dataset[0]["observation.state"])
    obs, _ = SO101PickPlaceEnv(reset_posture="settled").reset(seed=manifest["seeds"][0])
    np.testing.assert_allclose(first, obs["agent_pos"], atol=1e-5)
    peer, _ = SO101PickPlaceEnv().reset(seed=manifest["seeds"][0])
    assert np.abs(first[:3] - peer["agent_pos"][:3]).max() > 0.03  # the peer's reset starts elsewhere

    res = so101(root)
    assert res.returncode != 0 and "--env-options: {'reset_posture': 'settled'} there, {} now" in res.stderr
    res = so101(tmp_path / "b", "--env-option", "reset_pose=settled")
    assert res.returncode != 0 and "bgr_so101's env takes reset_posture; got reset_pose" in res.stderr
    res = so101(tmp_path / "c", "--env-option", "reset_posture=upright")
    assert res.returncode != 0 and "reset_posture must be one of ('peer', 'settled')" in res.stderr
    res = so101(tmp_path / "d", "--env-option", "reset_posture")
    assert res.returncode != 0 and "expected KEY=VALUE" in res.stderr
    assert not any((tmp_path / n).exists() or (tmp_path / f"{n}.shards").exists() for n in "bcd")
