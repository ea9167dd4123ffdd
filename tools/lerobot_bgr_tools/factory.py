"""Public builders the tools share: a task's EnvConfig and env, and a ``bgr`` policy over two checkpoints.

The benchmark, calibration, the examples and the measurement scripts under ``benchmarks/`` build their envs
and policies here, so none of them reaches into another tool's internals.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from lerobot_bgr_envs.entry_points import load_object
from lerobot_bgr_envs.tasks import TASKS


def policy_config(path):
    """A checkpoint's ``PreTrainedConfig`` (local dir or hub id), with LeRobot's policy types and ours registered
    first: they register when ``lerobot.policies`` is imported, which LeRobot's CLIs do and ``lerobot-bgr`` tools
    need not have done, and ``from_pretrained`` then refuses every type ("Policy type 'diffusion' ... is not
    registered. Available policy types: {}")."""
    import lerobot.policies  # noqa: F401  (registers LeRobot's policy configs)
    from lerobot.configs.policies import PreTrainedConfig

    import lerobot_policy_bgr  # noqa: F401  (registers bgr and bgr_value)

    return PreTrainedConfig.from_pretrained(path)


def trained_obs(config) -> dict:
    """The observation a policy was trained on, read off its input features, as env keywords."""
    from lerobot.configs.types import FeatureType
    from lerobot.utils.constants import OBS_ENV_STATE

    visual = [f for f in config.input_features.values() if f.type is FeatureType.VISUAL]
    if not visual:
        return {"obs_type": "state", "image_size": 84}
    obs_type = "pixels_state" if OBS_ENV_STATE in config.input_features else "pixels"
    return {"obs_type": obs_type, "image_size": int(visual[0].shape[-1])}


def env_config(env_type: str, variant: str, obs_type: str = "state", image_size: int = 84, **fields):
    """The LeRobot EnvConfig of one of the benchmark's tasks and variants; ``fields``: further EnvConfig fields
    (e.g. SimObjectLift's ``objects``), checked by the config itself."""
    if env_type not in TASKS:
        raise ValueError(f"unknown env type {env_type!r}; expected one of {sorted(TASKS)}")
    cls = load_object(TASKS[env_type].env_config)
    unknown = sorted(set(fields) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise ValueError(f"{env_type} has no env field {', '.join(map(repr, unknown))} (--env.<field> of LeRobot)")
    kw: dict = {"task": variant, **fields}
    if obs_type != "state":
        kw |= {"obs_type": obs_type, "image_size": image_size}
    return cls(**kw)


def make_env_fn(env_type: str, variant: str, obs_type: str = "state", image_size: int = 84, **fields) -> Callable:
    """A no-argument env constructor without gym's TimeLimit: :func:`~lerobot_bgr_tools.evaluate.evaluate`
    counts the horizon in policy steps (recovery excluded, as the paper)."""
    import gymnasium as gym

    cfg = env_config(env_type, variant, obs_type, image_size, **fields)
    kwargs = {k: v for k, v in cfg.gym_kwargs.items() if k != "max_episode_steps"}
    cls = load_object(gym.spec(cfg.gym_id).entry_point)
    return lambda: cls(**kwargs)


def make_bgr_policy(
    env_type: str,
    variant: str,
    base: Path | str,
    value: Path | str,
    mode: str = "bgr",
    *layers: dict,
    obs_type: str = "state",
    image_size: int = 84,
):
    """A ``bgr`` policy (and its processors) over trained base / value checkpoints, on the env's features,
    with the task's geometry (``TASKS[env_type].geometry``) and then ``layers`` of config overrides."""
    from lerobot.configs.types import FeatureType
    from lerobot.envs.utils import env_to_policy_features

    from lerobot_policy_bgr.bgr.configuration_bgr import make_bgr_config
    from lerobot_policy_bgr.bgr.modeling_bgr import BGRPolicy
    from lerobot_policy_bgr.bgr.processor_bgr import make_bgr_pre_post_processors

    feats = env_to_policy_features(env_config(env_type, variant, obs_type, image_size))
    cfg = make_bgr_config(
        load_object(TASKS[env_type].geometry),
        *layers,
        device="cpu",
        base_policy_path=str(base),
        value_policy_path=str(value),
        mode=mode,
        input_features={k: v for k, v in feats.items() if v.type is not FeatureType.ACTION},
        output_features={k: v for k, v in feats.items() if v.type is FeatureType.ACTION},
    )
    pre, post = make_bgr_pre_post_processors(cfg)
    return BGRPolicy(cfg), pre, post
