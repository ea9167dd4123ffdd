"""bgr over LeRobot's ``multi_task_dit`` base (a diffusion transformer with CLIP encoders, task-conditioned), for
both of its objectives, offline: a tiny random CLIP from a private hub cache (``tests/tiny_clip.py``) stands in for
``openai/clip-vit-base-patch16``, which proves the plumbing, not language understanding.

The sampler seam itself (encode once, LeRobot's own sampler, candidate steps, the task string) is tested with the
diffusion base in ``tests/test_sampling.py``, parametrised over base type and objective.
"""

import json
import os
import subprocess
import sys

import pytest
import torch
from point_policies import make_checkpoint, point_value_config
from test_policy_contract import dummy_features
from tiny_clip import clip_env, offline_clip

from lerobot_bgr.algorithm import MODES
from lerobot_bgr_tools.small_models import tiny_multi_task_dit_config

OBJECTIVES = ("diffusion", "flow_matching")


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_bgr_over_multi_task_dit_keeps_lerobots_policy_contract(objective, tmp_path):
    """Built from features alone (LeRobot's dummy camera + joints), saved with its base's type, loaded back equal."""
    from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig
    from lerobot_policy_bgr.bgr.modeling_bgr import BGRPolicy

    with offline_clip(tmp_path) as clip:
        base = tiny_multi_task_dit_config(clip, objective)
        base.image_resize_shape = (32, 32)  # the tiny CLIP's input size
        cfg = BGRConfig(device="cpu", base=base)
        cfg.input_features, cfg.output_features = dummy_features()
        policy = BGRPolicy(cfg)
        assert not policy.ready and policy.sampler.policy_type == "multi_task_dit"
        policy.save_pretrained(tmp_path / "bgr")
        saved = json.loads((tmp_path / "bgr" / "config.json").read_text())
        assert saved["base"]["type"] == "multi_task_dit" and saved["base"]["objective"] == objective
        loaded = BGRPolicy.from_pretrained(tmp_path / "bgr")
        assert loaded.base.config.objective == objective
        torch.testing.assert_close(list(policy.parameters()), list(loaded.parameters()), rtol=0, atol=0)


def run(cmd: list[str], env: dict, timeout: int = 600) -> subprocess.CompletedProcess:
    res = subprocess.run([sys.executable, "-m", *cmd], capture_output=True, text=True, timeout=timeout, env=env)
    assert res.returncode == 0, (cmd[:2], res.stdout[-2000:], res.stderr[-4000:])
    return res


@pytest.mark.slow
@pytest.mark.parametrize("objective", OBJECTIVES)
def test_multi_task_dit_base_trained_by_lerobot_then_bgr_modes_through_lerobot_eval(objective, tmp_path):
    """collect -> ``lerobot-train --policy.type=multi_task_dit`` (the task string tokenised by its own
    preprocessor) -> ``lerobot-bgr bundle`` / ``check`` -> the four modes through ``lerobot-eval`` on CaddyGrasp."""
    env = os.environ | {"OMP_NUM_THREADS": "1"} | clip_env(tmp_path)
    root, repo = tmp_path / "demos", "local/caddy_mtdit"
    run(["lerobot_bgr_tools.cli", "collect", "--env", "bgr_caddy", "--episodes", "2", "--root", str(root),
         "--repo-id", repo], env)  # fmt: skip
    train = tmp_path / "train"
    dims = {"horizon": 16, "n_action_steps": 8, "hidden_dim": 32, "num_layers": 2, "num_heads": 2,
            "timestep_embed_dim": 32, "tokenizer_max_length": 16, "num_inference_steps": 5,
            "num_integration_steps": 5, "noise_scheduler_type": "DDIM"}  # fmt: skip
    run(["lerobot.scripts.lerobot_train", "--policy.type=multi_task_dit", f"--policy.objective={objective}",
         "--policy.vision_encoder_name=bgr-test/tiny-clip", "--policy.text_encoder_name=bgr-test/tiny-clip",
         *(f"--policy.{k}={v}" for k, v in dims.items()), f"--dataset.repo_id={repo}", f"--dataset.root={root}",
         "--policy.device=cpu", "--policy.push_to_hub=false", "--steps=2", "--batch_size=4", "--num_workers=0",
         "--save_freq=2", "--env_eval_freq=0", "--wandb.enable=false", f"--output_dir={train}"], env)  # fmt: skip
    base = train / "checkpoints" / "last" / "pretrained_model"
    pre = json.loads((base / "policy_preprocessor.json").read_text())
    assert any(s.get("registry_name") == "tokenizer_processor" for s in pre["steps"])  # the task is tokenised
    value = make_checkpoint(point_value_config(), root, tmp_path / "value", repo=repo)

    bundle = tmp_path / "bgr"
    run(["lerobot_bgr_tools.cli", "bundle", "--base", str(base), "--value", str(value), "--out", str(bundle),
         "--set", "k=4", "interval_steps=10"], env)  # fmt: skip
    assert (
        "a bgr checkpoint; config, weights and processors pass"
        in run(["lerobot_bgr_tools.cli", "check", str(bundle)], env).stdout
    )
    assert json.loads((bundle / "config.json").read_text())["base"]["type"] == "multi_task_dit"
    for mode in MODES:
        out = tmp_path / f"eval_{mode}"
        res = run(["lerobot.scripts.lerobot_eval", f"--policy.path={bundle}", f"--policy.mode={mode}",
                   "--env.type=bgr_caddy", "--env.task=test", "--env.episode_length=24", "--eval.n_episodes=1",
                   "--eval.batch_size=1", "--policy.device=cpu", f"--output_dir={out}"], env)  # fmt: skip
        assert json.loads((out / "eval_info.json").read_text())["overall"]["n_episodes"] == 1
        assert "from scratch" not in res.stdout + res.stderr
