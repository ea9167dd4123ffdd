"""A value head that knows failure (``--policy.learn_from_failures``): labels of failed episodes, the errors that
name a missing success column, learning, the real lerobot-train CLI, and ``record-rollouts`` on the point env."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from lerobot.datasets import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.constants import REWARD
from point_policies import make_checkpoint, point_value_config, record_point_demos, tiny_diffusion_config

from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig

REPO = "local/failures"
SUCCESS_LENGTHS = (20, 24, 30)
FAILURE_LENGTHS = (50, 40)
SLIP = 12  # a failed episode progresses like a success for SLIP steps, then its grasp slips


def make_dataset(root: Path, with_reward: bool = True, failures: tuple[int, ...] = FAILURE_LENGTHS) -> LeRobotDataset:
    """Successful episodes whose ``environment_state`` is (progress, 0), then failed ones that progress like them
    for ``SLIP`` steps and then sit at (0.4, 1): a slipped grasp, marked by the second dim. Failed episodes start
    from another ``observation.state`` than the successful ones."""
    rng = np.random.default_rng(0)
    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "observation.environment_state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    if with_reward:
        features[REWARD] = {"dtype": "float32", "shape": (1,), "names": None}
    ds = LeRobotDataset.create(REPO, fps=20, features=features, root=root, use_videos=False)
    for n, failed in [(n, False) for n in SUCCESS_LENGTHS] + [(n, True) for n in failures]:
        for t in range(n):
            x = t / (n - 1)
            env = [x, 0.0] if not failed or t < SLIP else [0.4, 1.0]
            frame = {
                "observation.state": np.array([float(failed), 0.0], np.float32)
                + rng.normal(0, 0.01, 2).astype(np.float32),
                "observation.environment_state": np.asarray(env, np.float32)
                + rng.normal(0, 0.01, 2).astype(np.float32),
                "action": np.zeros(2, np.float32),
                "task": "lift",
            }
            if with_reward:
                frame[REWARD] = np.array([float(not failed and t == n - 1)], np.float32)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return LeRobotDataset(REPO, root=root)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> LeRobotDataset:
    return make_dataset(tmp_path_factory.mktemp("fail") / "data")


def head(ds, **overrides):
    cfg = BGRValueConfig(device="cpu", value_inputs="state", hidden_dims=(64, 64), dropout=0.0, **overrides)
    return make_policy(cfg, ds_meta=ds.meta)


def episode_batch(ds, episode: int) -> dict:
    eps = ds.meta.episodes
    start, n = int(eps["dataset_from_index"][episode]), int(eps["length"][episode])
    return {"index": torch.arange(start, start + n), "episode_index": torch.full((n,), episode)}


def test_failed_frames_are_labelled_zero_where_an_experts_whole_demo_still_followed(dataset):
    policy = head(dataset, learn_from_failures=True)
    horizon = round(np.mean(SUCCESS_LENGTHS))  # T: the mean successful episode, the monitor's scale
    assert policy.failure_horizon == horizon == 25
    for e, n in enumerate(SUCCESS_LENGTHS):  # the paper's labels, all used
        progress, weight = policy.progress_labels(episode_batch(dataset, e))
        torch.testing.assert_close(progress, torch.arange(n) / (n - 1))
        assert weight.tolist() == [1.0] * n
    for e, n in enumerate(FAILURE_LENGTHS, start=len(SUCCESS_LENGTHS)):
        progress, weight = policy.progress_labels(episode_batch(dataset, e))
        assert progress.tolist() == [0.0] * n
        # frame t is followed by n - t actions without success: labelled where that is >= T
        assert weight.tolist() == [1.0 if n - t >= horizon else 0.0 for t in range(n)]
    # the monitor's rate and the recovery's home come from the successful episodes only
    assert policy.config.episode_length_mean == pytest.approx(np.mean(SUCCESS_LENGTHS))
    assert policy.config.episode_length_by_task == {"lift": pytest.approx(np.mean(SUCCESS_LENGTHS))}
    assert abs(policy.config.start_state_mean[0]) < 0.05  # failed episodes start at state[0] = 1

    shorter = head(dataset, learn_from_failures=True, failure_horizon=10)
    _, weight = shorter.progress_labels(episode_batch(dataset, len(SUCCESS_LENGTHS)))
    assert int(weight.sum()) == FAILURE_LENGTHS[0] - 10 + 1


def test_the_paper_default_treats_every_episode_as_a_demo(dataset):
    policy = head(dataset)
    e = len(SUCCESS_LENGTHS)
    progress, weight = policy.progress_labels(episode_batch(dataset, e))
    torch.testing.assert_close(progress, torch.arange(FAILURE_LENGTHS[0]) / (FAILURE_LENGTHS[0] - 1))
    assert weight.min() == 1.0
    assert policy.config.episode_length_mean == pytest.approx(np.mean(SUCCESS_LENGTHS + FAILURE_LENGTHS))


def test_a_missing_or_uninformative_success_column_is_named(dataset, tmp_path):
    plain = make_dataset(tmp_path / "plain", with_reward=False)
    with pytest.raises(ValueError, match=r"'next.reward'.*record-rollouts"):
        head(plain, learn_from_failures=True)
    with pytest.raises(ValueError, match=r"'done'"):
        head(dataset, learn_from_failures=True, success_key="done")
    only_successes = make_dataset(tmp_path / "successes", failures=())
    with pytest.raises(ValueError, match="no failure to learn from"):
        head(only_successes, learn_from_failures=True)
    with pytest.raises(ValueError, match="failure_horizon must be >= 1"):
        BGRValueConfig(failure_horizon=0)


def train(policy, ds, steps: int = 300) -> None:
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=ds.meta.stats)
    loader = torch.utils.data.DataLoader(ds, batch_size=32, shuffle=True, generator=torch.Generator().manual_seed(0))
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    policy.train()
    done = 0
    while done < steps:
        for batch in loader:
            loss, _ = policy.forward(pre(batch))
            opt.zero_grad()
            loss.backward()
            opt.step()
            done += 1
            if done == steps:
                break
    policy.eval()
    return pre


def test_a_failure_aware_head_reads_low_progress_after_a_slip_and_keeps_the_demos(dataset):
    torch.manual_seed(0)
    aware, paper = head(dataset, learn_from_failures=True), head(dataset)
    torch.manual_seed(0)
    pre_aware = train(aware, dataset)
    torch.manual_seed(0)
    pre_paper = train(paper, dataset)
    slipped = dataset[int(dataset.meta.episodes["dataset_from_index"][3]) + 30]  # 30 steps after the start
    demo = [dataset[int(dataset.meta.episodes["dataset_from_index"][2]) + t] for t in (3, 15, 27)]

    def value(policy, pre, frames):
        batch = pre({k: torch.stack([f[k] for f in frames]) for k in frames[0] if k.startswith("observation")})
        with torch.no_grad():
            return policy.expected_progress(batch)

    assert value(aware, pre_aware, [slipped]).item() < 0.15  # V drops when the grasp has slipped
    assert value(paper, pre_paper, [slipped]).item() > 0.3  # expert-only labels call a slip progress
    on_demo = value(aware, pre_aware, demo)
    torch.testing.assert_close(on_demo, torch.tensor([3, 15, 27]) / 29, atol=0.12, rtol=0)


@pytest.mark.slow
def test_lerobot_train_learns_from_failures_and_the_checkpoint_reloads(dataset, tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "lerobot.scripts.lerobot_train", "--policy.type=bgr_value",
        f"--dataset.repo_id={REPO}", f"--dataset.root={dataset.root}", "--policy.device=cpu",
        "--policy.push_to_hub=false", "--policy.learn_from_failures=true", f"--output_dir={out}", "--steps=20",
        "--batch_size=8", "--num_workers=0", "--log_freq=10", "--save_freq=20", "--env_eval_freq=0",
        "--wandb.enable=false",
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=os.environ | {"OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-4000:]
    assert "failure_frames" in res.stderr + res.stdout
    from lerobot.configs.policies import PreTrainedConfig

    cfg = PreTrainedConfig.from_pretrained(out / "checkpoints" / "last" / "pretrained_model")
    assert cfg.learn_from_failures and cfg.episode_length_mean == pytest.approx(np.mean(SUCCESS_LENGTHS))


@pytest.mark.slow
def test_record_rollouts_keeps_failures_and_merges_with_the_demos(tmp_path):
    demos = tmp_path / "demos"
    record_point_demos(demos, episodes=6)
    base = make_checkpoint(tiny_diffusion_config(), demos, tmp_path / "base")  # untrained: it mostly fails
    value = make_checkpoint(point_value_config(), demos, tmp_path / "value")
    argv = ["record-rollouts", "--base", str(base), "--value", str(value), "--env", "bgr_point", "--out",
            str(tmp_path / "out"), "--episodes", "3", "--horizon", "12", "--merge-with", str(demos)]  # fmt: skip
    # as a user runs it: its own process, where no LeRobot policy type is registered until the tool does it
    res = subprocess.run([sys.executable, "-m", "lerobot_bgr_tools.cli", *argv], capture_output=True, text=True,
                         timeout=600, env=os.environ | {"OMP_NUM_THREADS": "1"})  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    import json

    record = json.loads((tmp_path / "out" / "outcomes.json").read_text())
    roll = LeRobotDataset("local/r", root=tmp_path / "out" / "rollouts")
    assert roll.meta.total_episodes == 3 and REWARD in roll.meta.features
    data = pq.read_table(next((tmp_path / "out" / "rollouts" / "data").rglob("*.parquet"))).to_pandas()
    rewards = data.groupby("episode_index")[REWARD].agg(lambda v: max(float(np.max(x)) for x in v))
    assert [r > 0 for r in rewards.tolist()] == record["success"]
    lengths = data.groupby("episode_index").size().tolist()
    assert all(n == 12 for n, ok in zip(lengths, record["success"], strict=True) if not ok)

    from lerobot_bgr_envs.point import PointGoalsEnv

    first = data[data["frame_index"] == 0].sort_values("episode_index")
    for seed, state in zip(record["seeds"], first["observation.state"], strict=True):
        obs, _ = PointGoalsEnv(task="train").reset(seed=seed)
        np.testing.assert_allclose(np.asarray(state), obs["agent_pos"], atol=1e-6)

    merged = LeRobotDataset("local/m", root=tmp_path / "out" / "demos_and_rollouts")
    assert merged.meta.total_episodes == 6 + 3
    mdata = pd_concat(tmp_path / "out" / "demos_and_rollouts")
    demo_rewards = mdata[mdata["episode_index"] < 6].groupby("episode_index")[REWARD]
    for _, v in demo_rewards:  # each demo marked successful on its last frame only
        flat = [float(np.max(x)) for x in v]
        assert flat[-1] == 1.0 and sum(flat[:-1]) == 0.0
    policy = make_policy(
        BGRValueConfig(device="cpu", value_inputs="state", learn_from_failures=True), ds_meta=merged.meta
    )
    assert policy.episode_succeeded.tolist() == [True] * 6 + record["success"]


def pd_concat(root: Path):
    import pandas as pd

    return pd.concat([pq.read_table(f).to_pandas() for f in sorted((root / "data").rglob("*.parquet"))])


def test_failure_value_benchmark_scores_heads_on_the_same_rollouts(tmp_path):
    """benchmarks/failure_value.py on synthetic traces: a head whose value drops at the failure catches it sooner
    (paired against one that reads progress over it), and a success with a dip counts as a false trigger."""

    from conftest import gaussian_bins

    from lerobot_bgr_tools.studies import failure_value as mod

    rate = 0.01
    steady = gaussian_bins([min(1.0, rate * t) for t in range(100)], std_bins=1.0).double()
    dip = gaussian_bins([rate * t if not 40 <= t < 60 else 0.1 for t in range(100)], std_bins=1.0).double()
    onset, n = 40, 120
    hopeful = gaussian_bins([rate * min(t, 60) * 0.99 + 0.2 * (t >= 60) for t in range(n)], std_bins=1.0).double()
    knowing = gaussian_bins([rate * t if t < onset + 3 else 0.02 for t in range(n)], std_bins=1.0).double()
    train_out = {"success": [True, True, False], "first_failure_step": [None, None, None]}
    test_out = {"success": [False, True], "first_failure_step": [onset, None]}
    monitor = {"expected_progress_per_step": rate, "k": 10, "n_std": 2.0, "num_bins": 50}
    rows = [
        mod.score(([steady, dip, steady], train_out), ([trace, steady], test_out), monitor)
        for trace in (hopeful, knowing)
    ]
    for r in rows:
        assert r["train_successes"] == 2 and r["false_trigger_rate"] == 0.5 and r["test_failing"] == 1
        assert r["cut"] == [False, True]  # the steady success is spared, the one that dipped is cut
    paper, aware = rows
    assert aware["detected"] == 1 and aware["delays"][0] <= 5
    assert paper["delays"][0] is None or paper["delays"][0] > aware["delays"][0] + 5
    assert aware["value_after_failure"] < 0.1 < paper["value_after_failure"]
    pair = mod.paired(paper["delays"], aware["delays"], horizon=n)
    assert (pair["sooner"], pair["later"], pair["ties"]) == (1, 0, 0)
    rows = [
        r | {"value": name, "rate_of": name, "n_std": 2.0, "progress_ratio": 1.0}
        for name, r in (("paper", paper), ("aware", aware))
    ]
    png = mod.plot(rows, tmp_path / "tradeoff.png")
    assert png.stat().st_size > 1000
    mod.save_traces(
        tmp_path / "aware_traces.pt", ([steady, dip, steady], train_out), ([knowing, steady], test_out), rate, 10
    )
    saved = torch.load(tmp_path / "aware_traces.pt")  # the format benchmarks/monitor_replay.py reads
    assert [(ok, onset) for ok, onset, _ in saved["runs"]["train"]] == [(True, None), (True, None), (False, None)]
    assert saved["runs"]["test"][0][:2] == (False, onset) and torch.equal(saved["runs"]["test"][0][2], knowing)
    assert saved["monitor"] == {"expected_progress_per_step": rate, "k": 10, "n_std": 2.0, "num_bins": 50}


def test_record_rollouts_refuses_env_options_its_env_does_not_take_before_loading_anything(tmp_path):
    """``--env-option`` (e.g. SO-101's ``reset_posture``) is checked against the env's config first: a field it
    lacks, or a value it rejects, is named, and nothing is loaded or written."""
    import subprocess
    import sys

    def run(option):
        cmd = [sys.executable, "-m", "lerobot_bgr_tools.cli", "record-rollouts", "--base", str(tmp_path / "none"),
               "--value", str(tmp_path / "none"), "--env", "bgr_so101", "--out", str(tmp_path / "out"),
               "--env-option", option]  # fmt: skip
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300)

    res = run("reset_pose=settled")
    assert res.returncode != 0 and "bgr_so101 has no env field 'reset_pose'" in res.stderr
    res = run("reset_posture=upright")
    assert res.returncode != 0 and "reset_posture must be one of ('peer', 'settled')" in res.stderr
    assert not (tmp_path / "out").exists()
