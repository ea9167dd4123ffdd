"""Processors of the ``bgr`` wrapper: no normalisation of its own.

The base and value sub-policies were trained with different statistics, so each normalises its own inputs
inside ``BGRPolicy`` with its own saved preprocessor; the wrapper's actions leave already in raw action
space. The step names are LeRobot's, so ``lerobot-eval``'s ``device_processor`` and
``rename_observations_processor`` overrides apply to a saved bgr checkpoint too.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines

from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig


def make_bgr_pre_post_processors(
    config: BGRConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]
]:
    """Rename -> AddBatch -> Device on the way in; Device(cpu) on the way out. ``dataset_stats`` is unused
    here on purpose: the sub-policies' processors hold the statistics."""
    s = make_default_policy_processor_steps(config, None)
    return make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim, s.to_device],
        output_steps=[s.to_cpu],
    )
