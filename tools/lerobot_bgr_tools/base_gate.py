"""The base-quality gate: is this base policy one that BGR can help?

BGR's premise (Section 1 of the paper) is a *competent* base that fails on a hidden change: it succeeds on the
training distribution, mostly with its first grasp, at about the experts' pace, and when it meets a change it
cannot see it stalls in a way the value head notices. A base that fails half of the training tasks, fumbles
through several grasps or moves at half the experts' pace gives BGR nothing to do but cut slow successes. The
gate measures the premise from the base's own rollouts before any BGR number, with one definition for every
task and preset, so that a BGR result on a base below it can be labelled as such.

Measured on *held-out* start states (neither the calibration's nor the evaluation's):
- on ``train``: success rate; single-attempt success (the episode succeeded and the policy commanded the
  gripper closed once, :attr:`EpisodeOutcome.gripper_closes`); mean policy steps to success against the demos';
  the fraction of the base's successes that the calibrated monitor would cut (replayed offline on each
  success's value trace, as :func:`lerobot_bgr.calibration.first_trigger` does);
- on the perturbed variant: of the rollouts that fail after the env flagged a failure (e.g. blocked by a barrier),
  the fraction the monitor catches within ``within`` steps of that onset, and the mean detection delay.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

from torch import Tensor


@dataclass(frozen=True)
class GateThresholds:
    """What a base must reach; one definition for every task and preset."""

    min_success: float = 0.85  # success rate on held-out train start states
    min_single_attempt: float = 0.6  # successes with one gripper close, of all episodes
    max_successes_cut: float = 0.10  # of the train successes, those the calibrated monitor would cut
    min_failures_caught: float = 0.8  # of the failing, flagged perturbed rollouts, those caught within ...
    within: int = 40  # ... this many steps of the env's failure onset


GATE = GateThresholds()


def _rate(hits: int, n: int) -> float | None:
    return hits / n if n else None


def gate_metrics(
    train_outcomes: Sequence,
    train_traces: Sequence[Tensor],
    test_outcomes: Sequence,
    test_traces: Sequence[Tensor],
    monitor: dict,
    *,
    expert_mean_length: float,
    train_judged: Sequence[Tensor | None] | None = None,
    test_judged: Sequence[Tensor | None] | None = None,
    thresholds: GateThresholds = GATE,
) -> dict:
    """The gate's numbers and verdict from base rollouts: ``*_outcomes`` are :class:`EpisodeOutcome` s (or
    objects with the same fields), ``*_traces`` each episode's value distributions ``[steps, B]`` up to its end,
    ``monitor`` the :class:`~lerobot_bgr.monitor.ProgressMonitor` keywords as bgr would run it (the calibrated
    ``progress_ratio`` included; ``stride`` is the policy's value stride), ``*_judged`` each episode's
    ``--policy.judge`` mask (None: every step).

    ``passed`` is True only when every check holds; a check that has nothing to measure (no success, no
    failing perturbed rollout) fails, and ``failed`` names each failed check with its number."""
    from lerobot_bgr.calibration import first_trigger

    if len(train_outcomes) != len(train_traces) or len(test_outcomes) != len(test_traces):
        raise ValueError("one value trace per episode is needed (record_values)")
    if not train_outcomes or not test_outcomes:
        raise ValueError("the gate needs base rollouts on both the train and the perturbed variant")
    if not expert_mean_length > 0:
        raise ValueError(f"expert_mean_length must be > 0, got {expert_mean_length}")
    mon = {k: v for k, v in monitor.items() if k != "stride"}
    stride = int(monitor.get("stride", 1))
    train_masks = list(train_judged) if train_judged is not None else [None] * len(train_outcomes)
    test_masks = list(test_judged) if test_judged is not None else [None] * len(test_outcomes)

    n = len(train_outcomes)
    successes = [i for i, o in enumerate(train_outcomes) if o.success]
    single = sum(train_outcomes[i].gripper_closes <= 1 for i in successes)  # 0: an env without a gripper
    steps = [train_outcomes[i].policy_steps for i in successes]
    cut = [
        train_outcomes[i].seed
        for i in successes
        if first_trigger(train_traces[i], mon, stride=stride, judged=train_masks[i]) is not None
    ]
    failing = [i for i, o in enumerate(test_outcomes) if not o.success and o.first_failure_step is not None]
    delays, missed = [], []
    for i in failing:
        onset = test_outcomes[i].first_failure_step
        t = first_trigger(test_traces[i], mon, stride=stride, start=onset, judged=test_masks[i])
        if t is not None and t - onset <= thresholds.within:
            delays.append(t - onset)
        else:
            missed.append(test_outcomes[i].seed)
    mean_steps = sum(steps) / len(steps) if steps else None
    out = {
        "train_episodes": n,
        "success": _rate(len(successes), n),
        "single_attempt_success": _rate(single, n),
        "mean_steps_to_success": mean_steps,
        "expert_mean_length": expert_mean_length,
        "steps_vs_expert": mean_steps / expert_mean_length if mean_steps is not None else None,
        "successes_cut": _rate(len(cut), len(successes)),
        "cut_seeds": cut,
        "test_episodes": len(test_outcomes),
        "test_success": _rate(sum(o.success for o in test_outcomes), len(test_outcomes)),
        "failing_flagged": len(failing),
        # failing perturbed rollouts the env never flagged: the gate cannot time their detection
        "failing_unflagged": sum(not o.success and o.first_failure_step is None for o in test_outcomes),
        "failures_caught": _rate(len(delays), len(failing)),
        "mean_detection_delay": sum(delays) / len(delays) if delays else None,
        "missed_seeds": missed,
        "progress_ratio": monitor.get("progress_ratio", 1.0),
        "thresholds": asdict(thresholds),
    }
    checks = {
        "success": (out["success"], lambda v: v >= thresholds.min_success, f">= {thresholds.min_success}"),
        "single_attempt_success": (
            out["single_attempt_success"],
            lambda v: v >= thresholds.min_single_attempt,
            f">= {thresholds.min_single_attempt}",
        ),
        "successes_cut": (
            out["successes_cut"],
            lambda v: v <= thresholds.max_successes_cut,
            f"<= {thresholds.max_successes_cut}",
        ),
        "failures_caught": (
            out["failures_caught"],
            lambda v: v >= thresholds.min_failures_caught,
            f">= {thresholds.min_failures_caught} within {thresholds.within} steps",
        ),
    }
    failed = []
    for name, (value, ok, need) in checks.items():
        if value is None or (isinstance(value, float) and math.isnan(value)):
            failed.append(f"{name}: nothing to measure (needs {need})")
        elif not ok(value):
            failed.append(f"{name} {value:.3f} (needs {need})")
    return out | {"passed": not failed, "failed": failed}


def gate_label(gate: dict | None) -> str:
    """How a BGR result on this base is to be labelled: "" when the base passed the gate, else why not."""
    if gate is None:
        return "base not gated"
    return "" if gate["passed"] else "base below the gate: " + "; ".join(gate["failed"])
