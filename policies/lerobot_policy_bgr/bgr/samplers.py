"""The sampler adapters, one per LeRobot base policy type, and the refusal of any other type.

The interface is :class:`~lerobot_policy_bgr.bgr.sampler_base.ChunkSampler`; each adapter lives in its own module
(``sampler_<type>.py``), the only place LeRobot's internals of that type are called.
"""

from __future__ import annotations

from lerobot_policy_bgr.bgr.sampler_base import ChunkSampler
from lerobot_policy_bgr.bgr.sampler_diffusion import DiffusionSampler
from lerobot_policy_bgr.bgr.sampler_multi_task_dit import MultiTaskDiTSampler

SAMPLERS: dict[str, type[ChunkSampler]] = {cls.policy_type: cls for cls in (DiffusionSampler, MultiTaskDiTSampler)}

__all__ = ["SAMPLERS", "ChunkSampler", "DiffusionSampler", "MultiTaskDiTSampler", "sampler_class_for", "sampler_for"]


def sampler_class_for(policy_type: str | None) -> type[ChunkSampler]:
    """The adapter class of ``policy_type``, or a message naming what a base must provide."""
    if policy_type not in SAMPLERS:
        raise ValueError(
            f"bgr cannot wrap a {policy_type!r} base: it needs a policy that samples action chunks from noise (so "
            f"that N candidates can be drawn per env, from one observation encoding, with given initial noise); "
            f"adapters exist for {', '.join(SAMPLERS)}"
        )
    return SAMPLERS[policy_type]


def sampler_for(policy) -> ChunkSampler:
    """The adapter of ``policy``'s type, built on it (which checks the LeRobot internals it calls)."""
    return sampler_class_for(getattr(getattr(policy, "config", None), "type", None))(policy)
