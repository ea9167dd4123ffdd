"""Loading, building, checking and saving the two sub-policies a ``bgr`` policy composes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import NormalizerProcessorStep, PolicyProcessorPipeline, UnnormalizerProcessorStep
from lerobot.utils.constants import ACTION

from lerobot_policy_bgr.bgr_value.modeling_bgr_value import BGRValuePolicy
from lerobot_policy_bgr.checkpoint_safety import UnsafeCheckpointError, check_checkpoint, local_checkpoint

CHECKPOINT_FILES = ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json")


@dataclass
class SubPolicy:
    """A trained policy with the processors (and so the normalisation stats) it was trained with."""

    policy: PreTrainedPolicy
    preprocessor: PolicyProcessorPipeline
    postprocessor: PolicyProcessorPipeline

    @property
    def ready(self) -> bool:
        """Whether it can act: its normaliser holds statistics (trained on, or loaded with, a dataset's)."""
        steps = [s for s in self.preprocessor.steps if isinstance(s, NormalizerProcessorStep)]
        return not steps or any(s.stats for s in steps)

    def stats(self) -> dict:
        """The normalisation statistics of its inputs and outputs (feature key -> {"min", "max", ...})."""
        out: dict = {}
        for pipe in (self.preprocessor, self.postprocessor):
            for step in pipe.steps:
                if isinstance(step, NormalizerProcessorStep | UnnormalizerProcessorStep):
                    out.update(step.stats or {})
        return out

    def save(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.policy.save_pretrained(directory)
        self.preprocessor.save_pretrained(directory)
        self.postprocessor.save_pretrained(directory)


def check_checkpoint_files(path: str, role: str) -> None:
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
    path = local_checkpoint(path)
    check_checkpoint_files(path, role)
    check_checkpoint(path, f"{role} sub-policy")  # before anything of it is loaded or built
    policy = load_strict(policy_cls, path, config, f"{role} sub-policy")
    pre, post = make_pre_post_processors(
        config, pretrained_path=path, preprocessor_overrides={"device_processor": {"device": device}}
    )
    return SubPolicy(policy, pre, post)


def load_strict(policy_cls, path: str, config: PreTrainedConfig | None, what: str, **kwargs):
    """LeRobot's ``from_pretrained`` with ``strict=True`` (LeRobot's default, False, loads a checkpoint with a
    missing tensor with only a warning, leaving that layer randomly initialised); a missing, unexpected or
    misshapen tensor is refused naming the weights file."""
    try:
        return policy_cls.from_pretrained(path, config=config, strict=True, **kwargs)
    except RuntimeError as e:
        if "state_dict" not in str(e) and "size mismatch" not in str(e) and "Missing" not in str(e):
            raise
        raise UnsafeCheckpointError(
            f"{what} weights {Path(path) / 'model.safetensors'} do not match the policy its config builds: {e}"
        ) from None


def build_sub_policy(config, policy_cls, input_features, output_features, dataset_stats, dataset_meta):
    """A fresh sub-policy on the features of the bgr policy's dataset, for joint training. Without dataset
    statistics it is built all the same (LeRobot's policy contract) but is not :attr:`SubPolicy.ready`."""
    config.input_features = dict(input_features)
    config.output_features = dict(output_features)
    kwargs = {"dataset_meta": dataset_meta} if policy_cls is BGRValuePolicy else {}
    policy = policy_cls(config, **kwargs)
    pre, post = make_pre_post_processors(config, dataset_stats=dataset_stats)
    return SubPolicy(policy, pre, post)


def make_sub_policies(config, dataset_stats=None, dataset_meta=None) -> tuple[SubPolicy, SubPolicy]:
    feats_in, feats_out = config.input_features or {}, config.output_features or {}
    base_cls = get_policy_class(config.base.type)  # a type with a sampler adapter (BGRConfig.validate checked)
    if config.base_policy_path:
        base = load_sub_policy(config.base_policy_path, config.base, base_cls, "base", config.device)
    else:
        base = build_sub_policy(config.base, base_cls, feats_in, feats_out, dataset_stats, None)
    if config.value_policy_path:
        value = load_sub_policy(config.value_policy_path, config.value, BGRValuePolicy, "value", config.device)
        if dataset_meta is not None:  # trained on (again) here: progress targets come from this dataset
            value.policy.set_dataset_meta(dataset_meta)
    else:
        value = build_sub_policy(config.value, BGRValuePolicy, feats_in, feats_out, dataset_stats, dataset_meta)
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
    key = config.action_space.state_key
    if key not in base.policy.config.input_features:
        raise ValueError(
            f"--policy.action_space.state_key {key!r} is not a base policy input "
            f"({sorted(base.policy.config.input_features)})"
        )
    if value.policy.config.num_bins != config.num_bins:
        raise ValueError(
            f"the value head has {value.policy.config.num_bins} bins, the bgr config expects {config.num_bins}"
        )
