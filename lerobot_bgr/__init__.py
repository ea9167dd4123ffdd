"""Bellman-Guided Retrials (BGR): value-based trial and error for pretrained robot policies.

Paper: "To Err is Robotic: Rapid Value-Based Trial-and-Error during Deployment". This package is the
framework-light method (torch only); the LeRobot policy types live in ``lerobot_policy_bgr``.
Algorithm 1 is laid out in :mod:`lerobot_bgr.algorithm`; :mod:`lerobot_bgr.step_loop` runs it step by step
for every caller, over an action space (:mod:`lerobot_bgr.action_space`) and a closed-loop recovery
(:mod:`lerobot_bgr.closed_loop`).
"""

from lerobot_bgr.action_space import ACTION_SPACES, ActionSpace
from lerobot_bgr.algorithm import MODES, BGRController
from lerobot_bgr.closed_loop import ClosedLoopRecovery
from lerobot_bgr.monitor import ProgressMonitor
from lerobot_bgr.progress import (
    DEFAULT_NUM_BINS,
    bellman_suboptimal,
    bin_centers,
    delta_distribution,
    delta_support,
    expected_progress,
    kstep_bellman_target,
    progress_to_bin,
    progress_upper_bound,
    soft_bin_targets,
    validate_distribution,
)
from lerobot_bgr.recovery import ActionLayout, IntervalRecovery, RetractRecovery
from lerobot_bgr.skew import AvoidanceMemory, candidate_clearance, skew_select, skew_select_batched
from lerobot_bgr.step_loop import BGRStepLoop, StepOutput
from lerobot_bgr.telemetry import StepRecord

__version__ = "0.1.0"

__all__ = [
    "ACTION_SPACES",
    "DEFAULT_NUM_BINS",
    "MODES",
    "ActionLayout",
    "ActionSpace",
    "AvoidanceMemory",
    "BGRController",
    "BGRStepLoop",
    "ClosedLoopRecovery",
    "IntervalRecovery",
    "ProgressMonitor",
    "RetractRecovery",
    "StepOutput",
    "StepRecord",
    "bellman_suboptimal",
    "bin_centers",
    "candidate_clearance",
    "delta_distribution",
    "delta_support",
    "expected_progress",
    "kstep_bellman_target",
    "progress_to_bin",
    "progress_upper_bound",
    "skew_select",
    "skew_select_batched",
    "soft_bin_targets",
    "validate_distribution",
]
