"""Demos and sub-policies on the PointGoals HiP-MDP, for the bgr policy tests."""

from __future__ import annotations

from pathlib import Path

from lerobot.datasets import LeRobotDataset

from lerobot_bgr_envs.point import BGR_GEOMETRY, PointGoalsEnv, PointGoalsExpert
from lerobot_bgr_envs.recording import record_demos
from lerobot_bgr_tools import small_models
from lerobot_bgr_tools.small_models import tiny_diffusion_config

REPO = "local/point"
point_value_config = small_models.state_value_config
# tiny_diffusion_config and point_value_config are re-exported for the tests
__all__ = ["tiny_diffusion_config", "point_value_config"]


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


def make_checkpoint(
    cfg, root: Path, out: Path, steps: int = 0, batch_size: int = 64, lr: float = 1e-3, seed: int = 0, repo: str = REPO
) -> Path:
    """:func:`lerobot_bgr_tools.small_models.make_checkpoint` on the point demos by default."""
    return small_models.make_checkpoint(cfg, root, out, repo, steps=steps, batch_size=batch_size, lr=lr, seed=seed)


def untrained_checkpoints(tmp: Path, episodes: int = 8) -> tuple[Path, Path]:
    """A random-weight diffusion base and value head in lerobot-train's layout, on a few point demos (plumbing
    tests: their outputs are noise-driven)."""
    record_point_demos(tmp / "demos", episodes=episodes)
    base = make_checkpoint(tiny_diffusion_config(), tmp / "demos", tmp / "base")
    value = make_checkpoint(point_value_config(), tmp / "demos", tmp / "value")
    return base, value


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
