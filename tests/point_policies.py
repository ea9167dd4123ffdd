"""Demos and sub-policies on the PointGoals HiP-MDP, for the bgr policy tests."""

from __future__ import annotations

import random
from pathlib import Path

import torch
from lerobot.datasets import LeRobotDataset
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from lerobot.policies.factory import make_policy, make_pre_post_processors

from lerobot_bgr_envs.point import BGR_GEOMETRY, PointGoalsEnv, PointGoalsExpert
from lerobot_bgr_envs.recording import record_demos
from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig

REPO = "local/point"
NORM = {"STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX", "VISUAL": "MEAN_STD"}


def record_point_demos(root: Path, episodes: int = 120, seed: int = 0) -> LeRobotDataset:
    ds, _ = record_demos(
        lambda: PointGoalsEnv(task="train"),
        PointGoalsExpert,
        root,
        REPO,
        range(seed, seed + episodes),
        use_videos=False,
    )
    return LeRobotDataset(REPO, root=root)


def tiny_diffusion_config() -> DiffusionConfig:
    return DiffusionConfig(
        device="cpu",
        horizon=16,
        n_action_steps=8,
        n_obs_steps=2,
        down_dims=(32, 64, 128),
        pretrained_backbone_weights=None,
        use_group_norm=True,
        noise_scheduler_type="DDIM",
        num_inference_steps=10,
        normalization_mapping=NORM,
        optimizer_lr=1e-3,
    )


def point_value_config() -> BGRValueConfig:
    return BGRValueConfig(device="cpu", value_inputs="state", hidden_dims=(128, 128), dropout=0.0)


def _train(policy, pre, root: Path, steps: int, batch_size: int, lr: float, seed: int, repo: str) -> None:
    if steps <= 0:
        return
    ds = LeRobotDataset(
        repo, root=root, delta_timestamps=resolve_delta_timestamps(policy.config, LeRobotDataset(repo, root=root).meta)
    )
    items = [ds[i] for i in range(len(ds))]  # state-only data: keep it in memory for speed
    rng = random.Random(seed)
    opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=lr)
    policy.train()
    for _ in range(steps):
        batch = torch.utils.data.default_collate(rng.sample(items, batch_size))
        loss, _ = policy.forward(pre(batch))
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()


def make_checkpoint(
    cfg, root: Path, out: Path, steps: int = 0, batch_size: int = 64, lr: float = 1e-3, seed: int = 0, repo: str = REPO
) -> Path:
    """A lerobot-train-like pretrained_model dir (config, weights, processors) for ``cfg`` on the demos."""
    torch.manual_seed(seed)
    meta = LeRobotDataset(repo, root=root).meta
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    _train(policy, pre, root, steps, batch_size, lr, seed, repo)
    out.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


# The geometry of the planar point robot, as bgr config overrides and as the equivalent CLI flags.
POINT_GEOMETRY = BGR_GEOMETRY


def _flag(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, tuple | list):
        return "[" + ",".join(str(x) for x in v) + "]"
    return str(v)


def cli_flags(overrides: dict, prefix: str = "--policy") -> list[str]:
    """``{"k": 8, "recovery": {"settle_steps": 0}}`` -> ``["--policy.k=8", "--policy.recovery.settle_steps=0"]``."""
    out = []
    for k, v in overrides.items():
        if isinstance(v, dict):
            out += cli_flags(v, f"{prefix}.{k}")
        else:
            out.append(f"{prefix}.{k}={_flag(v)}")
    return out


POINT_GEOMETRY_FLAGS = cli_flags(POINT_GEOMETRY)


def point_env_features(task: str = "test", **env_kwargs):
    from lerobot.configs.types import FeatureType
    from lerobot.envs.utils import env_to_policy_features

    from lerobot_bgr_envs.configs import BGRPointEnv

    feats = env_to_policy_features(BGRPointEnv(task=task, **env_kwargs))
    inputs = {k: v for k, v in feats.items() if v.type is not FeatureType.ACTION}
    outputs = {k: v for k, v in feats.items() if v.type is FeatureType.ACTION}
    return inputs, outputs


def make_bgr(base: Path, value: Path, mode: str = "bgr", env_kwargs: dict | None = None, **overrides):
    """A bgr policy over two checkpoints, on the point env's features, with its own processors."""
    from lerobot_policy_bgr.bgr.configuration_bgr import make_bgr_config
    from lerobot_policy_bgr.bgr.modeling_bgr import BGRPolicy
    from lerobot_policy_bgr.bgr.processor_bgr import make_bgr_pre_post_processors

    inputs, outputs = point_env_features(**(env_kwargs or {}))
    cfg = make_bgr_config(
        POINT_GEOMETRY,
        overrides,
        device="cpu",
        base_policy_path=str(base),
        value_policy_path=str(value),
        mode=mode,
        input_features=inputs,
        output_features=outputs,
    )
    pre, post = make_bgr_pre_post_processors(cfg)
    return BGRPolicy(cfg), pre, post
