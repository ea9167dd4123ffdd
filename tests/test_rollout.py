"""bgr deployed like on a real robot: ``lerobot-rollout --strategy.type=episodic --policy.path=<bgr checkpoint>
--robot.type=bgr_sim_franka``, a policy that reads only cameras and proprio (what ``lerobot-rollout`` passes), BGR's
decisions in the ``--policy.telemetry_path`` sidecar, the scene reset by LeRobot's return-to-initial-position.

The models are tiny and barely trained (CPU-sized plumbing): success is not the point, that the monitor runs,
triggers and recovers inside LeRobot's rollout engine, and that every episode starts from a reset policy, is.
"""

import json
import os
import subprocess
import sys
from dataclasses import replace

import pytest
import torch
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from point_policies import make_checkpoint, tiny_diffusion_config

from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig

CLI_ENV = os.environ | {"OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}


def pixel_diffusion_config() -> DiffusionConfig:
    """The tiny base with a camera crop, LeRobot's default normalisation and DDIM-5."""
    return replace(
        tiny_diffusion_config(),
        crop_shape=(28, 28),
        num_inference_steps=5,
        normalization_mapping=DiffusionConfig().normalization_mapping,
    )


@pytest.mark.slow
def test_bgr_through_lerobot_rollout_on_the_sim_franka(tmp_path):
    from lerobot.datasets import LeRobotDataset

    from lerobot_bgr_envs.franka_env import BGR_GEOMETRY
    from lerobot_bgr_tools.bundle import bundle

    torch.set_num_threads(1)
    demos, repo = tmp_path / "demos", "bgr-tests/objectlift_pixels"
    cmd = [sys.executable, "-m", "lerobot_bgr_tools.cli", "collect", "--env", "bgr_objectlift", "--episodes", "3",
           "--root", str(demos), "--repo-id", repo, "--obs-type", "pixels", "--image-size", "32",
           "--workers", "2"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-3000:]
    # cameras and proprio only: the features the simulated robot gives lerobot-rollout
    assert set(LeRobotDataset(repo, root=demos).meta.features) >= {
        "observation.state", "observation.images.agentview", "observation.images.eye_in_hand"}  # fmt: skip
    base = make_checkpoint(pixel_diffusion_config(), demos, tmp_path / "base", steps=5, batch_size=8, repo=repo)
    value_cfg = BGRValueConfig(device="cpu", value_inputs="images", hidden_dims=(64,), image_feature_dim=32)
    value = make_checkpoint(value_cfg, demos, tmp_path / "value", steps=5, batch_size=8, repo=repo)
    # a sensitive monitor (mean shortfall over 4 steps, no 2-sigma margin), so that these barely trained
    # models trigger within a short episode
    overrides = {**BGR_GEOMETRY, "k": 4, "n_std": 0.0, "num_samples": 4}
    policy = bundle(str(base), str(value), tmp_path / "bgr", "absolute_ee", overrides)

    telemetry, events, root = tmp_path / "bgr_telemetry.jsonl", tmp_path / "robot_events.jsonl", tmp_path / "rollout"
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_rollout", "--strategy.type=episodic",
           f"--policy.path={policy}", f"--policy.telemetry_path={telemetry}", "--policy.device=cpu",
           "--robot.type=bgr_sim_franka", "--robot.task=bgr_objectlift", "--robot.variant=adversarial",
           "--robot.image_size=32", f"--robot.events_path={events}", "--dataset.repo_id=bgr-tests/rollout_bgr",
           f"--dataset.root={root}", "--dataset.num_episodes=2", "--dataset.episode_time_s=8",
           "--dataset.reset_time_s=0.5", "--dataset.single_task=lift the object", "--dataset.push_to_hub=false",
           "--fps=20", "--play_sounds=false", "--display_data=false"]  # fmt: skip
    # --inference.type=rtc would drive predict_action_chunk from a background thread, past the monitor: refused
    # when the policy loads, before the robot is touched, pointing to sync
    rtc = subprocess.run([*cmd, "--inference.type=rtc"], capture_output=True, text=True, timeout=900, env=CLI_ENV)
    refused = "RTC inference is not supported by policy type 'bgr'"
    assert rtc.returncode != 0 and refused in rtc.stderr, rtc.stderr[-3000:]
    assert "--inference.type=sync" in rtc.stderr and not events.exists() and not root.exists()

    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-4000:]

    ds = LeRobotDataset("bgr-tests/rollout_bgr", root=root)
    assert ds.meta.total_episodes == 2
    lengths = [int(n) for n in ds.meta.episodes["length"]]
    records = [json.loads(line) for line in telemetry.read_text().splitlines()]
    by_episode = {e: [r for r in records if r["episode"] == e] for e in sorted({r["episode"] for r in records})}
    # the engine resets the policy before each episode: two rollouts, one record per recorded frame
    assert sorted(by_episode) == [0, 1]
    assert [len(by_episode[e]) for e in (0, 1)] == lengths
    assert any(r["triggered"] for r in records) and any(r["recovering"] for r in records)
    # a reset policy starts with no remembered failures, however many the last episode had
    assert by_episode[1][0]["num_avoid"] == 0 and by_episode[1][0]["step"] == 0
    # the scene was reset between the episodes by LeRobot's return-to-initial-position (and at teardown)
    log = [json.loads(line) for line in events.read_text().splitlines()]
    resets = [e["scene"] for e in log if e.get("reset")]
    assert resets[:2] == [0, 1]
    steps = [sum(1 for e in log if e.get("scene") == s and "step" in e) for s in (0, 1)]
    assert steps == lengths  # each episode's frames stepped its own scene
