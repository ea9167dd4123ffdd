"""The bgr_value policy: targets, the real lerobot-train CLI, reload, reports, bad input, learning."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.datasets import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from safetensors.torch import load_file
from synthetic_dataset import IMAGE_KEY, make_progress_dataset

from lerobot_bgr_tools.value_report import predict_episodes, rank_correlation
from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig
from lerobot_policy_bgr.bgr_value.modeling_bgr_value import BGRValuePolicy

REPO = "local/bgr_progress"


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data") / "progress"
    make_progress_dataset(root, num_episodes=6)
    return root


@pytest.fixture(scope="module")
def trained(dataset_root, tmp_path_factory) -> Path:
    """A bgr_value checkpoint made by the real `lerobot-train` entry point (30 CPU steps)."""
    out = tmp_path_factory.mktemp("train") / "run"
    cmd = [
        sys.executable,
        "-m",
        "lerobot.scripts.lerobot_train",
        "--policy.type=bgr_value",
        f"--dataset.repo_id={REPO}",
        f"--dataset.root={dataset_root}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--output_dir={out}",
        "--steps=30",
        "--batch_size=8",
        "--num_workers=0",
        "--log_freq=10",
        "--save_freq=30",
        "--env_eval_freq=0",
        "--wandb.enable=false",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=os.environ | {"OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-4000:]
    assert "mae_progress" in res.stderr + res.stdout  # the head's own metrics are logged by lerobot-train
    return out / "checkpoints" / "last" / "pretrained_model"


def make_head(dataset_root, **overrides):
    ds = LeRobotDataset(REPO, root=dataset_root)
    cfg = BGRValueConfig(device="cpu", **overrides)
    return make_policy(cfg, ds_meta=ds.meta), ds


def test_progress_targets_from_episode_metadata(dataset_root):
    policy, ds = make_head(dataset_root)
    eps = ds.meta.episodes
    start, length = int(eps["dataset_from_index"][1]), int(eps["length"][1])
    batch = {"index": torch.tensor([start, start + 1, start + length - 1]), "episode_index": torch.tensor([1, 1, 1])}
    torch.testing.assert_close(policy.progress_targets(batch), torch.tensor([0.0, 1 / (length - 1), 1.0]))
    assert policy.config.episode_length_mean == pytest.approx(sum(eps["length"]) / len(eps["length"]))
    assert policy.config.expected_progress_per_step == pytest.approx(1 / policy.config.episode_length_mean)
    with pytest.raises(ValueError, match="outside their episodes"):
        policy.progress_targets({"index": torch.tensor([start + length]), "episode_index": torch.tensor([1])})


def test_cli_checkpoint_reloads_with_equal_parameters_and_processors(trained, dataset_root):
    cfg = PreTrainedConfig.from_pretrained(trained)
    assert cfg.type == "bgr_value" and cfg.episode_length_mean > 0
    policy = BGRValuePolicy.from_pretrained(trained, config=cfg)
    saved = load_file(trained / "model.safetensors")
    state = policy.state_dict()
    assert set(saved) == set(state)
    for k, v in saved.items():
        torch.testing.assert_close(state[k], v)
    pre, _ = make_pre_post_processors(
        cfg, pretrained_path=str(trained), preprocessor_overrides={"device_processor": {"device": "cpu"}}
    )
    ds = LeRobotDataset(REPO, root=dataset_root)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=5)))
    probs = policy.predict_value_distribution(pre(batch))
    assert probs.shape == (5, 50)
    torch.testing.assert_close(probs.sum(-1), torch.ones(5))
    assert policy.expected_progress(pre(batch)).shape == (5,)


def test_value_report_writes_plot_and_calibration(trained, dataset_root, tmp_path):
    from lerobot_bgr_tools.cli import main

    assert (
        main(
            [
                "value-report",
                "--value-path",
                str(trained),
                "--repo-id",
                REPO,
                "--root",
                str(dataset_root),
                "--episodes",
                "4",
                "5",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["episodes"] == [4, 5]
    assert 0 <= report["false_trigger_rate"] <= 1 and report["nll_true_bin"] > 0
    assert 0 <= report["mae_progress"] <= 1
    assert (tmp_path / "value_report.png").stat().st_size > 5_000
    with pytest.raises(FileNotFoundError, match="missing"):
        main(
            [
                "value-report",
                "--value-path",
                str(tmp_path),
                "--repo-id",
                REPO,
                "--root",
                str(dataset_root),
                "--episodes",
                "0",
                "--out",
                str(tmp_path),
            ]
        )


def test_value_report_refuses_missing_episodes_and_another_envs_dataset(trained, dataset_root, tmp_path):
    from lerobot_bgr_tools.cli import main

    def report(root, *episodes):
        args = ["value-report", "--value-path", str(trained), "--repo-id", REPO, "--root", str(root), "--episodes"]
        return main([*args, *map(str, episodes), "--out", str(tmp_path)])

    with pytest.raises(ValueError, match=r"episodes \[40, 41\] are not in dataset"):  # not a hub look-up
        report(dataset_root, 4, 40, 41)
    from point_policies import record_point_demos

    point = tmp_path / "point"
    record_point_demos(point, episodes=2)
    with pytest.raises(ValueError, match=r"the value head reads observation.images.cam, which dataset local/point"):
        main(["value-report", "--value-path", str(trained), "--repo-id", "local/point", "--root", str(point),
              "--episodes", "0", "--out", str(tmp_path)])  # fmt: skip


def test_bad_input_errors_name_the_keys(dataset_root):
    state_only = {
        "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
        "observation.environment_state": PolicyFeature(FeatureType.ENV, (2,)),
    }
    with pytest.raises(ValueError, match=r"needs camera features.*observation.state"):
        BGRValuePolicy(BGRValueConfig(device="cpu", value_inputs="images", input_features=state_only))
    policy, ds = make_head(dataset_root)
    with pytest.raises(ValueError, match=rf"missing input keys \['{IMAGE_KEY}'\]"):
        policy.predict_value_distribution({"observation.state": torch.zeros(1, 4)})
    with pytest.raises(ValueError, match="built for"):
        policy.predict_value_distribution({IMAGE_KEY: torch.zeros(1, 3, 16, 16)})
    with pytest.raises(NotImplementedError, match="not an action policy"):
        policy.select_action({})
    with pytest.raises(ValueError, match="value_inputs must be one of"):
        BGRValueConfig(value_inputs="pixels")


def test_state_only_head_and_auto_inputs(dataset_root):
    policy, _ = make_head(dataset_root, value_inputs="state")
    assert not policy.encoders and policy.config.value_state_keys == [
        "observation.state",
        "observation.environment_state",
    ]
    image_policy, _ = make_head(dataset_root)
    assert image_policy.config.value_image_keys == [IMAGE_KEY] and image_policy.config.value_state_keys == []


@pytest.mark.slow
def test_learns_visible_progress_on_held_out_episodes(tmp_path):
    """A few hundred steps on images where progress is visible -> rank correlation > 0.8 on unseen episodes."""
    torch.manual_seed(0)
    root = tmp_path / "learn"
    make_progress_dataset(root, num_episodes=10, seed=1)
    train = LeRobotDataset(REPO, root=root, episodes=list(range(8)))
    held_out = LeRobotDataset(REPO, root=root, episodes=[8, 9])
    cfg = BGRValueConfig(device="cpu")
    policy = make_policy(cfg, ds_meta=train.meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=train.meta.stats)
    opt = torch.optim.AdamW(policy.parameters(), lr=cfg.optimizer_lr)
    loader = torch.utils.data.DataLoader(train, batch_size=16, shuffle=True, drop_last=True)
    policy.train()
    step = 0
    while step < 300:
        for batch in loader:
            loss, _ = policy(pre(batch))
            opt.zero_grad()
            loss.backward()
            opt.step()
            step += 1
            if step == 300:
                break
    policy.eval()
    episodes = predict_episodes(policy, pre, held_out)
    assert sorted(episodes) == [8, 9]
    for ev in episodes.values():
        assert rank_correlation(ev.expected, ev.true_progress) > 0.8


def test_a_non_finite_input_stops_training_naming_its_episode_frame_and_key(dataset_root):
    """NaN data must not train silently into a checkpoint of NaN weights: the loss names where it came from."""
    policy, ds = make_head(dataset_root, value_inputs="state")
    batch = torch.utils.data.default_collate([ds[i] for i in range(4)])
    loss, _ = policy.forward(batch)
    assert torch.isfinite(loss)
    batch["observation.state"][2, 0] = float("nan")
    ep, frame = int(batch["episode_index"][2]), int(batch["frame_index"][2])
    match = rf"non-finite loss at episode {ep}, frame {frame} .*: non-finite values in observation.state;"
    with pytest.raises(FloatingPointError, match=match):
        policy.forward(batch)


def test_value_reads_of_a_dataset_name_a_non_finite_key_episode_and_frame(dataset_root):
    """value-report and calibrate --rollouts read datasets through predict_episodes: a NaN frame is named."""
    from lerobot_bgr_tools.value_report import check_finite_frames

    _, ds = make_head(dataset_root, value_inputs="state")
    batch = torch.utils.data.default_collate([ds[i] for i in range(3)])
    check_finite_frames(batch)
    batch["observation.state"][1, 2] = float("inf")
    ep, frame = int(batch["episode_index"][1]), int(batch["frame_index"][1])
    with pytest.raises(ValueError, match=rf"observation.state is not finite at episode {ep}, frame {frame}"):
        check_finite_frames(batch)


def test_lerobot_train_on_a_dataset_with_nan_frames_fails_naming_them(dataset_root, tmp_path):
    """Through lerobot-train, as a user runs it: one episode's states NaN (the dataset's stats untouched), and the
    run stops with the episode, the frame and the key instead of saving a checkpoint of NaN weights."""
    import shutil

    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = tmp_path / "nan"
    shutil.copytree(dataset_root, root)
    (data,) = root.glob("data/**/*.parquet")
    table = pq.read_table(data)
    states = np.array(table["observation.state"].to_pylist(), np.float32)
    states[np.array(table["episode_index"].to_pylist()) == 0] = np.nan
    column = pa.array(states.tolist(), type=table.schema.field("observation.state").type)
    pq.write_table(table.set_column(table.schema.get_field_index("observation.state"), "observation.state", column),
                   data)  # fmt: skip
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_train", "--policy.type=bgr_value",
           "--policy.value_inputs=state", f"--dataset.repo_id={REPO}", f"--dataset.root={root}", "--policy.device=cpu",
           "--policy.push_to_hub=false", f"--output_dir={out}", "--steps=10", "--batch_size=8", "--num_workers=0",
           "--save_freq=10", "--env_eval_freq=0", "--wandb.enable=false"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=os.environ | {"OMP_NUM_THREADS": "1"})
    assert res.returncode != 0
    assert "non-finite loss at episode 0, frame" in res.stderr and "non-finite values in observation.state" in (
        res.stderr
    ), res.stderr[-3000:]
    assert not (out / "checkpoints").exists()


def test_value_report_replays_a_calibration_and_skip_near_done(trained, dataset_root, tmp_path):
    """``value-report`` replays the monitor as it would be deployed: at a calibration's ratio (a refused one named),
    and with ``--skip-near-done``, which can only remove false triggers (a trigger needs its shortfall *and* room
    below the top bin)."""
    from lerobot_bgr_tools.cli import main

    base = ["value-report", "--value-path", str(trained), "--repo-id", REPO, "--root", str(dataset_root),
            "--episodes", "0", "1", "2", "3", "4", "5"]  # fmt: skip
    reports = {}
    for name, extra in (("paper", []), ("skip", ["--skip-near-done"]), ("ratio", ["--progress-ratio", "0.5"])):
        assert main([*base, "--out", str(tmp_path / name), *extra]) == 0
        reports[name] = json.loads((tmp_path / name / "report.json").read_text())
    assert reports["skip"]["monitor"]["skip_near_done"] and reports["ratio"]["monitor"]["progress_ratio"] == 0.5
    assert reports["skip"]["false_trigger_rate"] <= reports["paper"]["false_trigger_rate"]
    assert reports["ratio"]["false_trigger_rate"] <= reports["paper"]["false_trigger_rate"]  # a lower bar
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"progress_ratio": 0.5, "reason": "conformal refused"}))
    assert main([*base, "--out", str(tmp_path / "cal"), "--calibration", str(cal)]) == 0
    replayed = json.loads((tmp_path / "cal" / "report.json").read_text())
    assert replayed["trigger_steps"] == reports["ratio"]["trigger_steps"]
    cal.write_text("{}")
    with pytest.raises(SystemExit, match="no progress_ratio in it"):
        main([*base, "--out", str(tmp_path / "bad"), "--calibration", str(cal)])


@pytest.mark.slow
def test_two_process_lerobot_train_of_bgr_value_ranks_held_out_progress_like_one_process(tmp_path):
    """``torchrun --nproc_per_node=2 lerobot-train --policy.type=bgr_value`` on CPU (gloo): the log says two
    processes (effective batch 2 x 32), and its head ranks and fits the progress of 4 held-out point demos as a
    one-process run of the same budget does (rank correlation >= 0.95, MAE <= 0.05)."""
    from point_policies import REPO as POINT_REPO
    from point_policies import record_point_demos

    from lerobot_bgr_tools.value_report import load_value_head

    root = tmp_path / "demos"
    record_point_demos(root, episodes=24)
    bin_dir = Path(sys.executable).parent
    flags = ["--policy.type=bgr_value", "--policy.value_inputs=state", "--policy.hidden_dims=[128,128]",
             "--policy.dropout=0.0", f"--dataset.repo_id={POINT_REPO}", f"--dataset.root={root}",
             "--dataset.episodes=[" + ",".join(map(str, range(20))) + "]", "--policy.device=cpu",
             "--policy.push_to_hub=false", "--steps=1500", "--batch_size=32", "--num_workers=0", "--log_freq=500",
             "--save_freq=1500", "--env_eval_freq=0", "--wandb.enable=false", "--seed=0"]  # fmt: skip
    held_out = LeRobotDataset(POINT_REPO, root=root, episodes=[20, 21, 22, 23])
    for nproc in (2, 1):
        head = [str(bin_dir / "torchrun"), f"--nproc_per_node={nproc}"] if nproc > 1 else []
        out = tmp_path / f"run{nproc}"
        cmd = [*head, str(bin_dir / "lerobot-train"), *flags, f"--output_dir={out}"]
        env = os.environ | {"OMP_NUM_THREADS": "1"}
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
        assert res.returncode == 0, res.stderr[-4000:]
        assert f"Effective batch size: 32 x {nproc} = {32 * nproc}" in res.stdout + res.stderr
        policy, pre = load_value_head(out / "checkpoints" / "last" / "pretrained_model")
        episodes = predict_episodes(policy, pre, held_out, 64)
        mae = sum(float((e.expected - e.true_progress).abs().mean()) for e in episodes.values()) / len(episodes)
        assert mae <= 0.05, (nproc, mae)
        assert min(rank_correlation(e.expected, e.true_progress) for e in episodes.values()) >= 0.95, nproc
