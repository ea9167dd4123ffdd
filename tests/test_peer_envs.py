"""bgr on other people's envs (EE-delta actions), end to end through LeRobot's CLIs: demos by
``lerobot-bgr collect``, tiny sub-policies, ``lerobot-eval --policy.type=bgr`` on the perturbed variant with no
geometry flags beyond the action space, and the same models in-process, where the telemetry shows triggers
and closed-loop recoveries that reached home."""

import json
import os
import subprocess
import sys

import pytest
import torch
from point_policies import make_checkpoint, point_value_config, tiny_diffusion_config

CLI_ENV = os.environ | {"OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
PEERS = {  # env type -> (wrapper, demos, fps, monitor look-back k)
    "bgr_so101": ("lerobot_bgr_envs.so101:SO101PickPlaceEnv", 30, 10, 10),
    "bgr_fetch": ("lerobot_bgr_envs.fetch:FetchPickPlaceEnv", 30, 25, 8),
}
# 8-20 min each on 2 cores: `full` tests. In CI the delta_ee action space goes end to end through the smoke_peers
# benchmark test (Fetch: collect -> lerobot-train -> lerobot-eval --policy.type=bgr), its closed-loop recovery in
# test_closed_loop.py, and each wrapper's quirks in test_so101.py / test_fetch.py


@pytest.mark.slow
@pytest.mark.full
@pytest.mark.parametrize("env_type", sorted(PEERS))
def test_bgr_on_ee_deltas_collect_train_eval(env_type, tmp_path):
    import importlib

    from lerobot.configs.types import FeatureType
    from lerobot.datasets import LeRobotDataset
    from lerobot.envs.factory import make_env_config
    from lerobot.envs.utils import env_to_policy_features

    from lerobot_bgr_tools.evaluate import evaluate
    from lerobot_policy_bgr.bgr.configuration_bgr import make_bgr_config
    from lerobot_policy_bgr.bgr.modeling_bgr import BGRPolicy
    from lerobot_policy_bgr.bgr.processor_bgr import make_bgr_pre_post_processors

    spec, episodes, fps, k = PEERS[env_type]
    torch.set_num_threads(1)
    root, repo = tmp_path / "demos", f"local/{env_type}"
    cmd = [sys.executable, "-m", "lerobot_bgr_tools.cli", "collect", "--env", env_type, "--episodes", str(episodes),
           "--root", str(root), "--repo-id", repo, "--workers", "2"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-3000:]
    meta = LeRobotDataset(repo, root=root).meta
    assert meta.total_episodes == episodes and meta.fps == fps
    base = make_checkpoint(tiny_diffusion_config(), root, tmp_path / "base", steps=600, repo=repo)
    value = make_checkpoint(point_value_config(), root, tmp_path / "value", steps=300, repo=repo)

    out = tmp_path / "eval"
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_eval", f"--env.type={env_type}", "--env.task=test",
           "--eval.n_episodes=2", "--eval.batch_size=2", "--policy.type=bgr", f"--policy.base_policy_path={base}",
           f"--policy.value_policy_path={value}", "--policy.action_space.type=delta_ee", f"--policy.k={k}",
           "--policy.device=cpu", f"--output_dir={out}"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-4000:]
    assert json.loads((out / "eval_info.json").read_text())["overall"]["n_episodes"] == 2

    feats = env_to_policy_features(make_env_config(env_type, task="test"))
    cfg = make_bgr_config(
        {"action_space": {"type": "delta_ee"}, "k": k},
        device="cpu",
        base_policy_path=str(base),
        value_policy_path=str(value),
        input_features={key: v for key, v in feats.items() if v.type is not FeatureType.ACTION},
        output_features={key: v for key, v in feats.items() if v.type is FeatureType.ACTION},
    )
    policy = BGRPolicy(cfg)
    space = policy.action_space
    assert (space.kind, space.position, space.state_position, space.gripper, space.gripper_open) == (
        "delta_ee",
        (0, 1, 2),
        (0, 1, 2),
        3,
        1.0,
    )
    # half the demos' gripper span: SO-101's command runs 1 (open) to 0, Fetch's 1 to -1
    assert space.grasp_threshold == {"bgr_so101": 0.5, "bgr_fetch": 1.0}[env_type]
    # the same demos declared absolute: their deltas span far less than the observed positions, and bgr says so
    cfg.action_space = type(cfg.action_space)(type="absolute_ee")
    with pytest.raises(ValueError, match="do not look like absolute_ee targets"):
        BGRPolicy(cfg)
    cfg.action_space = type(cfg.action_space)(type="delta_ee")
    pre, post = make_bgr_pre_post_processors(cfg)
    module, name = spec.split(":")
    env_cls = getattr(importlib.import_module(module), name)
    outcomes = evaluate(policy, pre, post, lambda: env_cls("test"), list(range(100, 104)), horizon=150)
    assert sum(o.recoveries for o in outcomes) > 0
    ended = [r.recovery_outcome for r in policy.telemetry if r.recovery_outcome]
    assert "home" in ended, ended


@pytest.mark.parametrize("env_type", ["bgr_so101", "bgr_fetch"])
def test_peer_envs_render_on_a_machine_without_a_display(env_type):
    """lerobot-eval records videos through ``render()``; the peers' envs render through MuJoCo's default GL (GLFW),
    which fails without a display ("gladLoadGL error"). The plugin, imported as LeRobot imports it at start-up,
    makes headless EGL the default before MuJoCo is imported, and keeps a ``MUJOCO_GL`` the user set."""
    code = (
        "import os, gymnasium as gym, lerobot_policy_bgr\n"
        "from lerobot_bgr_envs.tasks import TASKS\n"
        f"env = gym.make(TASKS[{env_type!r}].gym_id, task='test')\n"
        "env.reset(seed=0)\n"
        "frame = env.unwrapped.render()\n"
        "print(os.environ['MUJOCO_GL'], frame.shape, int(frame.std() > 0))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "PYOPENGL_PLATFORM")}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    gl, *_, drawn = res.stdout.split()
    assert gl == "egl" and drawn == "1", res.stdout
    kept = subprocess.run([sys.executable, "-c", "import os, lerobot_policy_bgr; print(os.environ['MUJOCO_GL'])"],
                          capture_output=True, text=True, timeout=300, env=env | {"MUJOCO_GL": "osmesa"})  # fmt: skip
    assert kept.stdout.split()[-1] == "osmesa", kept.stderr[-2000:]
