"""Bellman-Guided Retrials (BGR): value-based trial and error for pretrained robot policies.

Paper: "To Err is Robotic: Rapid Value-Based Trial-and-Error during Deployment". This package is the
framework-light method: torch and numpy (the demo adds tqdm, :mod:`lerobot_bgr.plots` matplotlib), never
LeRobot; the LeRobot policy types live in ``lerobot_policy_bgr``.
Algorithm 1 is laid out in :mod:`lerobot_bgr.algorithm`; :mod:`lerobot_bgr.step_loop` runs it step by step
for every caller, over an action space (:mod:`lerobot_bgr.action_space`) and a closed-loop recovery
(:mod:`lerobot_bgr.closed_loop`).
"""

import importlib

# public name -> submodule; imported on first use (PEP 562), so that ``lerobot-bgr --help`` and the
# subcommands that need no torch do not pay for it
_EXPORTS = {
    "ACTION_SPACES": "action_space",
    "ActionSpace": "action_space",
    "MODES": "algorithm",
    "BGRController": "algorithm",
    "ClosedLoopRecovery": "closed_loop",
    "IntervalRecovery": "monitor",
    "JUDGE_RULES": "monitor",
    "MonitorOptions": "monitor",
    "ProgressMonitor": "monitor",
    **{
        name: "progress"
        for name in (
            "DEFAULT_NUM_BINS",
            "bellman_suboptimal",
            "bin_centers",
            "delta_distribution",
            "delta_support",
            "expected_progress",
            "kstep_bellman_target",
            "progress_to_bin",
            "progress_upper_bound",
            "soft_bin_targets",
            "validate_distribution",
        )
    },
    "ActionLayout": "recovery",
    "RetractRecovery": "recovery",
    "RecoveryOptions": "recovery_options",
    "AVOID_RULES": "skew",
    "SkewOptions": "skew",
    "AvoidanceMemory": "skew",
    "candidate_clearance": "skew",
    "skew_select": "skew",
    "skew_select_batched": "skew",
    "SKEW_POINTS": "skew",
    "strategy_points": "skew",
    "BGRStepLoop": "step_loop",
    "StepOutput": "step_loop",
    "StepRecord": "telemetry",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"lerobot_bgr.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'lerobot_bgr' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


__version__ = "0.1.0"

__all__ = sorted(_EXPORTS)  # the public names are the keys of _EXPORTS
