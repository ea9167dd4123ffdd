"""Loading, building, checking and saving the two sub-policies a ``bgr`` policy composes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
from lerobot.policies.factory import make_pre_post_processors
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import PolicyProcessorPipeline
from lerobot.utils.constants import ACTION

from lerobot_policy_bgr.bgr_value.modeling_bgr_value import BGRValuePolicy

CHECKPOINT_FILES = ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json")


@dataclass
class SubPolicy:
    """A trained policy with the processors (and so the normalisation stats) it was trained with."""

    policy: PreTrainedPolicy
    preprocessor: PolicyProcessorPipeline
    postprocessor: PolicyProcessorPipeline

    def save(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.policy.save_pretrained(directory)
        self.preprocessor.save_pretrained(directory)
        self.postprocessor.save_pretrained(directory)


def is_local(path: str) -> bool:
    """A hub id is ``owner/name``; anything else (or anything that exists on disk) is a local path."""
    p = Path(path)
    return p.exists() or p.is_absolute() or path.startswith(".") or path.count("/") != 1


def check_checkpoint_files(path: str, role: str) -> None:
    if not is_local(path):
        return  # a hub id: huggingface_hub reports what is missing
    p = Path(path)
    if not p.is_dir():
        raise FileNotFoundError(f"{role} checkpoint {p} does not exist")
    missing = [f for f in CHECKPOINT_FILES if not (p / f).is_file()]
    if missing:
        raise FileNotFoundError(
            f"{role} checkpoint {p} is missing {missing}: bgr needs the sub-policy's weights and its saved "
            f"processors (the normalisation stats it was trained with); use a lerobot-train pretrained_model dir"
        )


def load_sub_policy(path: str, config: PreTrainedConfig, policy_cls, role: str, device: str) -> SubPolicy:
    check_checkpoint_files(path, role)
    policy = policy_cls.from_pretrained(path, config=config)
    pre, post = make_pre_post_processors(
        config, pretrained_path=path, preprocessor_overrides={"device_processor": {"device": device}}
    )
    return SubPolicy(policy, pre, post)


def build_sub_policy(config, policy_cls, input_features, output_features, dataset_stats, dataset_meta, role):
    """A fresh sub-policy for joint training, on the features of the bgr policy's dataset."""
    if dataset_stats is None:
        raise ValueError(
            f"bgr has no {role} policy: give --policy.{role}_policy_path=<{role} checkpoint>, or train one "
            f"with lerobot-train --policy.type=bgr on a dataset"
        )
    config.input_features = dict(input_features)
    config.output_features = dict(output_features)
    kwargs = {"dataset_meta": dataset_meta} if policy_cls is BGRValuePolicy else {}
    policy = policy_cls(config, **kwargs)
    pre, post = make_pre_post_processors(config, dataset_stats=dataset_stats)
    return SubPolicy(policy, pre, post)


def make_sub_policies(config, dataset_stats=None, dataset_meta=None) -> tuple[SubPolicy, SubPolicy]:
    feats_in, feats_out = config.input_features or {}, config.output_features or {}
    if config.base_policy_path:
        base = load_sub_policy(config.base_policy_path, config.base, DiffusionPolicy, "base", config.device)
    else:
        base = build_sub_policy(config.base, DiffusionPolicy, feats_in, feats_out, dataset_stats, None, "base")
    if config.value_policy_path:
        value = load_sub_policy(config.value_policy_path, config.value, BGRValuePolicy, "value", config.device)
        if dataset_meta is not None and config.value.episode_length_mean is None:
            value.policy.set_dataset_meta(dataset_meta)
    else:
        value = build_sub_policy(
            config.value, BGRValuePolicy, feats_in, feats_out, dataset_stats, dataset_meta, "value"
        )
    return base, value


def check_compatibility(config, base: SubPolicy, value: SubPolicy) -> None:
    """Raise at build time, not mid-episode, when the pieces cannot work together."""
    env_in = config.input_features or {}
    if env_in:
        for role, needed in (
            ("base", base.policy.config.input_features),
            (
                "value",
                {
                    k: value.policy.config.input_features[k]
                    for k in value.policy.config.value_image_keys + value.policy.config.value_state_keys
                },
            ),
        ):
            missing = sorted(set(needed) - set(env_in))
            if missing:
                raise ValueError(
                    f"the {role} policy expects inputs {missing} that the env/dataset does not provide "
                    f"(it provides {sorted(env_in)}); rename them with --rename_map or use matching cameras"
                )
            for k in needed:
                if tuple(needed[k].shape) != tuple(env_in[k].shape):
                    raise ValueError(
                        f"the {role} policy was trained on {k} of shape {tuple(needed[k].shape)}, the env "
                        f"provides {tuple(env_in[k].shape)}"
                    )
    act = base.policy.config.output_features.get(ACTION)
    if act is None:
        raise ValueError("the base policy has no 'action' output feature")
    action_dim = int(act.shape[0])
    env_act = (config.output_features or {}).get(ACTION)
    if env_act is not None and int(env_act.shape[0]) != action_dim:
        raise ValueError(f"the base policy outputs {action_dim}-D actions, the env expects {env_act.shape[0]}-D")
    if any(not 0 <= d < action_dim for d in config.skew_action_dims):
        raise ValueError(f"skew_action_dims {tuple(config.skew_action_dims)} out of range for {action_dim}-D actions")
    for name, span in (
        ("action_position_dims", config.action_position_dims),
        ("action_rotation_dims", config.action_rotation_dims),
    ):
        if span is not None and not 0 <= span[0] < span[1] <= action_dim:
            raise ValueError(f"{name} {tuple(span)} is not a slice of the {action_dim}-D actions")
    if config.gripper_index is not None and not 0 <= config.gripper_index < action_dim:
        raise ValueError(f"gripper_index {config.gripper_index} out of range for {action_dim}-D actions")
    feats = base.policy.config.input_features
    if config.avoid_state_key not in feats:
        raise ValueError(f"avoid_state_key {config.avoid_state_key!r} is not a base policy input ({sorted(feats)})")
    state_dim = int(feats[config.avoid_state_key].shape[0])
    for name, dims in (
        ("avoid_state_dims", config.avoid_state_dims),
        ("eef_pos_state_dims", config.eef_pos_state_dims),
    ):
        if any(not 0 <= d < state_dim for d in dims):
            raise ValueError(f"{name} {tuple(dims)} out of range for the {state_dim}-D {config.avoid_state_key}")
    lo, hi = config.action_position_dims
    if len(config.eef_pos_state_dims) != hi - lo:
        raise ValueError(f"eef_pos_state_dims {config.eef_pos_state_dims} must match action_position_dims ({lo}, {hi})")
    if value.policy.config.num_bins != config.num_bins:
        raise ValueError(
            f"the value head has {value.policy.config.num_bins} bins, the bgr config expects {config.num_bins}"
        )
