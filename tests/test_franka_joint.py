"""A Franka task with joint-position actions: demos relabelled with the joints the scripted expert reached,
replayed by a joint-position controller, and bgr on them end to end (``--policy.action_space.type=joint_position``)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from point_policies import make_checkpoint, point_value_config, tiny_diffusion_config

from lerobot_bgr_envs.experts import ObjectLiftExpert
from lerobot_bgr_envs.objectlift import SimObjectLiftEnv, make_env

CLI_ENV = os.environ | {"OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}


def test_relabelled_demos_replay_under_joint_control():
    demo, joint = make_env("train", control="joint"), SimObjectLiftEnv("train", control="joint")
    assert demo.action_names[-1] == "gripper" and joint.action_space.shape == (8,)
    for seed in (0, 1):
        obs, _ = demo.reset(seed=seed)
        expert, labels = ObjectLiftExpert(demo, np.random.default_rng(seed)), []
        for _ in range(250):
            obs, _, _, _, info = demo.step(expert.act())
            labels.append(demo.action_label)
            if info["is_success"]:
                break
        assert info["is_success"] and obs["agent_pos"].shape == (8,)
        start, _ = joint.reset(seed=seed)
        np.testing.assert_allclose(start["agent_pos"], demo.reset(seed=seed)[0]["agent_pos"], atol=1e-6)
        for a in labels + labels[-1:] * 10:  # the joint targets alone, open loop, lift the object again
            _, _, _, _, info = joint.step(a)
            if info["is_success"]:
                break
        assert info["is_success"], seed
    with pytest.raises(ValueError, match=r"action must have shape \(8,\) = \[joints\(7\), gripper\]"):
        joint.step(np.zeros(7))


@pytest.mark.slow
def test_bgr_on_joint_positions_collect_train_eval(tmp_path):
    from lerobot.configs.types import FeatureType
    from lerobot.datasets import LeRobotDataset
    from lerobot.envs.utils import env_to_policy_features

    from lerobot_bgr_envs.configs import BGRObjectLiftEnv
    from lerobot_bgr_tools.evaluate import evaluate
    from lerobot_policy_bgr.bgr.configuration_bgr import make_bgr_config
    from lerobot_policy_bgr.bgr.modeling_bgr import BGRPolicy
    from lerobot_policy_bgr.bgr.processor_bgr import make_bgr_pre_post_processors

    torch.set_num_threads(1)
    root, repo = tmp_path / "demos", "local/objectlift_joint"
    cmd = [sys.executable, "-m", "lerobot_bgr_tools.cli", "collect", "--env", "bgr_objectlift", "--control", "joint",
           "--episodes", "16", "--root", str(root), "--repo-id", repo, "--workers", "2"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=1200, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-3000:]
    meta = LeRobotDataset(repo, root=root).meta
    assert meta.features["action"]["shape"] == (8,) and meta.features["action"]["names"][-1] == "gripper"
    base = make_checkpoint(tiny_diffusion_config(), root, tmp_path / "base", steps=400, repo=repo)
    value = make_checkpoint(point_value_config(), root, tmp_path / "value", steps=300, repo=repo)

    out = tmp_path / "eval"
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_eval", "--env.type=bgr_objectlift", "--env.control=joint",
           "--env.task=adversarial", "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.type=bgr",
           f"--policy.base_policy_path={base}", f"--policy.value_policy_path={value}",
           "--policy.action_space.type=joint_position", "--policy.device=cpu", f"--output_dir={out}"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=1200, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-4000:]
    assert json.loads((out / "eval_info.json").read_text())["overall"]["n_episodes"] == 1

    feats = env_to_policy_features(BGRObjectLiftEnv(task="adversarial", control="joint"))
    cfg = make_bgr_config(
        {"action_space": {"type": "joint_position"}, "k": 10},
        device="cpu",
        base_policy_path=str(base),
        value_policy_path=str(value),
        input_features={k: v for k, v in feats.items() if v.type is not FeatureType.ACTION},
        output_features={k: v for k, v in feats.items() if v.type is FeatureType.ACTION},
    )
    policy = BGRPolicy(cfg)
    space = policy.action_space
    # derived from the dataset through the value head: the gripper by name, opened as the demos start
    assert (space.kind, space.position, space.gripper, space.gripper_open) == (
        "joint_position",
        tuple(range(7)),
        7,
        -1.0,
    )
    assert space.grasp_threshold == 1.0  # half the demos' [-1, 1] gripper span
    scale = policy.skew_scale(space)
    assert scale is not None and scale.shape == (7,) and (scale > 0).all()  # per-joint ranges of the demos
    pre, post = make_bgr_pre_post_processors(cfg)
    env = lambda: SimObjectLiftEnv("adversarial", control="joint")  # noqa: E731
    outcomes = evaluate(policy, pre, post, env, [100, 101], horizon=120)
    assert sum(o.recoveries for o in outcomes) > 0
    ended = [r.recovery_outcome for r in policy.telemetry if r.recovery_outcome]
    assert ended and set(ended) <= {"home", "budget", "blocked"}, ended
