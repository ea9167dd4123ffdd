"""Small sub-policies trained in-process in seconds: for tests, benchmarks and examples on CPU.

Users train with ``lerobot-train`` (``benchmark_training.train_policy`` drives it); this module writes the same
``pretrained_model`` layout (config, weights, processors) without a subprocess, so that a test or a timing script
can have a trained base and value head on PointGoals-sized data in seconds.
"""

from __future__ import annotations

import random
from pathlib import Path

import torch
from lerobot.datasets import LeRobotDataset
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from lerobot.policies.factory import make_policy, make_pre_post_processors

from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig

# min-max for every low-dimensional input and the actions (the point tasks' ranges are known), mean-std for images
NORM = {"STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX", "VISUAL": "MEAN_STD"}


def tiny_diffusion_config() -> DiffusionConfig:
    """A diffusion base small enough to train in seconds on CPU (DDIM-10 at inference)."""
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


def tiny_multi_task_dit_config(clip: str, objective: str = "diffusion"):
    """A ``multi_task_dit`` base small enough to train in seconds on CPU, over the CLIP named ``clip`` (a tiny
    random one from :mod:`lerobot_bgr_tools.offline_clip`): DDIM-10 for ``objective="diffusion"``, 10 Euler steps
    for ``"flow_matching"``. Needs ``transformers`` (the ``multi-task-dit`` extra)."""
    from lerobot.policies.multi_task_dit.configuration_multi_task_dit import MultiTaskDiTConfig

    return MultiTaskDiTConfig(
        device="cpu",
        horizon=16,
        n_action_steps=8,
        n_obs_steps=2,
        objective=objective,
        noise_scheduler_type="DDIM",
        num_inference_steps=10,
        num_integration_steps=10,
        hidden_dim=32,
        num_layers=2,
        num_heads=2,
        timestep_embed_dim=32,
        dropout=0.0,
        vision_encoder_name=clip,
        text_encoder_name=clip,
        tokenizer_max_length=16,
        image_crop_shape=None,
        normalization_mapping=NORM,
        optimizer_lr=1e-3,
    )


def state_value_config() -> BGRValueConfig:
    """A state-only value head (an MLP over observation.state and environment_state)."""
    return BGRValueConfig(device="cpu", value_inputs="state", hidden_dims=(128, 128), dropout=0.0)


def train_in_process(policy, pre, root: Path, steps: int, batch_size: int, lr: float, seed: int, repo: str) -> None:
    """``steps`` AdamW updates on random batches of the dataset at ``root``, held in memory (small data only)."""
    if steps <= 0:
        return
    meta = LeRobotDataset(repo, root=root).meta
    ds = LeRobotDataset(repo, root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    items = [ds[i] for i in range(len(ds))]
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
    cfg, root: Path, out: Path, repo: str, steps: int = 0, batch_size: int = 64, lr: float = 1e-3, seed: int = 0
) -> Path:
    """A lerobot-train-like ``pretrained_model`` dir (config, weights, processors) for ``cfg`` on the demos."""
    torch.manual_seed(seed)
    meta = LeRobotDataset(repo, root=root).meta
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    train_in_process(policy, pre, root, steps, batch_size, lr, seed, repo)
    out.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out
