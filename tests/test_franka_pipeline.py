"""Franka tasks end to end: collect -> LeRobotDataset v3 -> lerobot-train diffusion -> lerobot-eval; teleop."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from lerobot.datasets import LeRobotDataset
from scipy.spatial.transform import Rotation

from lerobot_bgr_envs.caddy import CaddyGraspEnv
from lerobot_bgr_envs.experts import CaddyExpert
from lerobot_bgr_envs.objects import candidate_pool
from lerobot_bgr_tools.teleop import DeviceTeleop, record_teleop

CLI_ENV = os.environ | {"OMP_NUM_THREADS": "1"}
ENV_STATE = {"bgr_caddy": 5, "bgr_objectlift": 10}


def run(cmd, timeout=900):
    res = subprocess.run([sys.executable, "-m", *cmd], capture_output=True, text=True, timeout=timeout, env=CLI_ENV)
    assert res.returncode == 0, (res.stdout[-2000:], res.stderr[-4000:])
    return res


class ScriptedDevice:
    """A stand-in for a keyboard / SpaceMouse: replays an expert as device deltas (robosuite's interface)."""

    def __init__(self, env, reset_first_attempt: bool = True):
        self.env, self.attempt, self.reset_first = env, -1, reset_first_attempt

    def start_control(self):
        self.attempt += 1
        self.expert = CaddyExpert(self.env, np.random.default_rng(self.attempt))
        state = self.env.eef_state()
        self.pos, self.rot, self.steps = state[:3].astype(float), Rotation.from_rotvec(state[3:6]), 0

    def get_controller_state(self):
        self.steps += 1
        target = self.expert.act()
        dpos = target[:3] - self.pos
        drot = (self.rot.inv() * Rotation.from_rotvec(target[3:6])).as_rotvec()
        self.pos, self.rot = target[:3].astype(float), Rotation.from_rotvec(target[3:6])
        reset = self.reset_first and self.attempt == 0 and self.steps == 30
        return {"dpos": dpos, "raw_drotation": drot, "grasp": int(target[6] > 0), "reset": reset}


def test_teleop_records_device_demos_and_discards_resets(tmp_path):
    env = CaddyGraspEnv("train")
    ds, result = record_teleop(
        env,
        DeviceTeleop(ScriptedDevice(env)),
        tmp_path / "teleop",
        "local/teleop",
        2,
        seed=0,
        max_steps=250,
        use_videos=False,
        progress=False,
    )
    assert result == {"kept": [1, 2], "rejected": [0]}  # attempt 0 was reset by the operator
    ds = LeRobotDataset("local/teleop", root=tmp_path / "teleop")
    assert ds.meta.total_episodes == 2 and ds.meta.features["action"]["shape"] == (7,)
    actions = np.stack([ds.hf_dataset[i]["action"] for i in range(len(ds))])
    assert (actions[:, 6] == 1.0).any() and (actions[:, 6] == -1.0).any()  # the grasp came through
    env.close()


def test_teleop_refuses_bad_device_output():
    env = CaddyGraspEnv("train")
    obs, _ = env.reset(seed=0)

    class Broken:
        def get_controller_state(self):
            return {"dpos": np.array([np.nan, 0, 0]), "raw_drotation": np.zeros(3), "grasp": 0, "reset": False}

    teleop = DeviceTeleop(Broken())
    teleop.start(obs["agent_pos"])
    with pytest.raises(ValueError, match="device gave dpos"):
        teleop.act()
    env.close()


@pytest.mark.slow
# SimObjectLift in CI (~4 min; it also runs select-adversarial); CaddyGrasp's collect -> lerobot-train ->
# lerobot-eval runs there in the smoke_franka benchmark test, so here it is a `full` test
@pytest.mark.parametrize("env_type", [pytest.param("bgr_caddy", marks=pytest.mark.full), "bgr_objectlift"])
def test_collect_train_eval_on_franka_env(env_type, tmp_path):
    root = tmp_path / "demos"
    run(
        [
            "lerobot_bgr_tools.cli",
            "collect",
            "--env",
            env_type,
            "--episodes",
            "3",
            "--root",
            str(root),
            "--repo-id",
            f"local/{env_type}",
            "--obs-type",
            "pixels_state",
            "--image-size",
            "64",
            "--workers",
            "2",
        ]
    )
    ds = LeRobotDataset(f"local/{env_type}", root=root)
    assert ds.meta.total_episodes == 3 and ds.meta.fps == 20
    assert set(ds.meta.video_keys) == {"observation.images.agentview", "observation.images.eye_in_hand"}
    assert ds.meta.features["observation.state"]["shape"] == (7,)
    assert ds.meta.features["observation.environment_state"]["shape"] == (ENV_STATE[env_type],)
    lengths = list(ds.meta.episodes["length"])
    assert all(40 <= n <= 160 for n in lengths), lengths  # expert demos, slow ones rejected
    frame = ds[len(ds) - 1]
    assert (
        frame["observation.images.agentview"].shape == (3, 64, 64)
        and frame["observation.images.agentview"].std() > 0.02
    )

    train_out = tmp_path / "train"
    run(
        [
            "lerobot.scripts.lerobot_train",
            "--policy.type=diffusion",
            f"--dataset.repo_id=local/{env_type}",
            f"--dataset.root={root}",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--steps=2",
            "--batch_size=4",
            "--num_workers=0",
            "--save_freq=2",
            "--env_eval_freq=0",
            "--wandb.enable=false",
            "--policy.pretrained_backbone_weights=null",
            "--policy.use_group_norm=true",
            "--policy.crop_shape=[56,56]",
            "--policy.horizon=16",
            "--policy.n_action_steps=8",
            "--policy.down_dims=[32,64,128]",
            "--policy.noise_scheduler_type=DDIM",
            "--policy.num_inference_steps=5",
            f"--output_dir={train_out}",
        ]
    )
    ckpt = train_out / "checkpoints" / "last" / "pretrained_model"

    objects = []
    if env_type == "bgr_objectlift":
        # the paper's adversarial selection with this (barely trained) base: every pool object tried, the least
        # successful kept, then evaluated through lerobot-eval's --env.objects
        sel = tmp_path / "adversarial.json"
        # the expert's tries say whether a retry can lift an object at all: the pool's first two are dumbbells the
        # expert never lifts, the third a box it does; --min-expert-success keeps the dumbbells out of the pick
        run(["lerobot_bgr_tools.cli", "select-adversarial", "--base", str(ckpt), "--out", str(sel), "--pool", "3",
             "--n", "1", "--episodes", "2", "--horizon", "6", "--expert-episodes", "1",
             "--min-expert-success", "0.5"])  # fmt: skip
        selection = json.loads(sel.read_text())
        assert set(selection["success"]) == set(selection["expert_success"]) == {o.id for o in candidate_pool(3)}
        assert all(0 <= r <= 1 for r in selection["success"].values())
        assert selection["expert_success"] == {"pool000_dumbbell": 0.0, "pool001_dumbbell": 0.0, "pool002_box": 1.0}
        assert selection["selected"] == ["pool002_box"] and selection["min_expert_success"] == 0.5
        objects = [f"--env.objects=[{','.join(selection['selected'])}]"]

    eval_out = tmp_path / "eval"
    run(
        [
            "lerobot.scripts.lerobot_eval",
            f"--policy.path={ckpt}",
            f"--env.type={env_type}",
            "--env.task=test",
            "--env.obs_type=pixels_state",
            "--env.image_size=64",
            "--env.episode_length=24",
            "--eval.n_episodes=2",
            "--eval.batch_size=2",
            "--eval.use_async_envs=true",
            "--policy.device=cpu",
            f"--output_dir={eval_out}",
            *objects,
        ]
    )
    info = json.loads((eval_out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    assert list(eval_out.glob("videos/*/eval_episode_0.mp4"))  # env.render() frames became a video
