"""Processors of the ``bgr_value`` head: LeRobot's default scaffold with the head's own stats."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig


def make_bgr_value_pre_post_processors(
    config: BGRValueConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]
]:
    """Rename -> AddBatch -> Device -> Normalize (inputs), Unnormalize -> Device(cpu) (outputs).

    The step names are LeRobot's (``rename_observations_processor``, ``device_processor``,
    ``normalizer_processor``...), so ``lerobot-eval`` / ``lerobot-train`` overrides find them, and the
    normaliser's stats are saved next to the checkpoint: the ``bgr`` wrapper reloads them to feed the head
    inputs normalised exactly as in training, independently of the base policy's stats.
    """
    return make_default_pre_post_processors(config, dataset_stats)
