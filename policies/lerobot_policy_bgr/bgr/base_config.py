"""The ``base`` sub-config of a ``bgr`` policy: any LeRobot policy config, chosen by its ``type``.

``--policy.base.type=multi_task_dit`` picks the base type for joint training (``lerobot-train --policy.type=bgr``),
and a saved bgr ``config.json`` records it as ``"base": {"type": ...}``. A draccus choice type over LeRobot's own
policy registry, with ``diffusion`` as the default choice: a config saved before the base was polymorphic
(config version 2, whose ``base`` has no ``type`` key) reads as the diffusion base it was, and
``--policy.base.horizon=16`` without a type keeps meaning the diffusion base. Which types bgr can wrap is the
sampler registry's decision (:func:`lerobot_policy_bgr.bgr.samplers.sampler_class_for`), checked at build.
"""

from __future__ import annotations

from lerobot.configs import PreTrainedConfig
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

DEFAULT_BASE_TYPE = "diffusion"


class BasePolicyConfig:
    """draccus' choice protocol over LeRobot's policy registry, defaulting to ``diffusion`` (annotation only: the
    value is the chosen type's own config, e.g. a ``DiffusionConfig``). Any registered type decodes (so a saved or
    given type bgr cannot wrap reaches ``BGRConfig.validate`` and its message); the known choices are the
    wrappable ones."""

    @classmethod
    def get_choice_class(cls, name: str):
        return PreTrainedConfig.get_choice_class(name)

    @classmethod
    def get_known_choices(cls) -> dict:
        # only the types with a sampler adapter: what --help lists, and what keeps draccus from nesting bgr in its
        # own base (all of LeRobot's registry includes bgr, whose base would offer bgr again, without end)
        from lerobot_policy_bgr.bgr.samplers import SAMPLERS

        known = PreTrainedConfig.get_known_choices()
        return {name: known[name] for name in SAMPLERS if name in known}

    @classmethod
    def get_choice_name(cls, subcls) -> str:
        return PreTrainedConfig.get_choice_name(subcls)

    @classmethod
    def default_choice_name(cls) -> str:
        return DEFAULT_BASE_TYPE


def default_base() -> DiffusionConfig:
    # No pretrained ResNet weights (they cannot always be downloaded); GroupNorm then, as LeRobot requires.
    return DiffusionConfig(pretrained_backbone_weights=None, use_group_norm=True, device="cpu")
