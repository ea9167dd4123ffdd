"""Named rules as tables: which steps the progress test judges, which failures skew remembers.

Both are functions of an attempt's signals as :class:`~lerobot_bgr.step_loop.BGRStepLoop` tracks them
(``grasped``: the attempt has commanded a grasp; ``lag``: its largest command-to-position gap, state units),
returning a ``[num_envs]`` bool mask, or None for "everywhere" (the paper's). A new rule is one entry in its
table below and one test; the tables' keys are what the CLI accepts (``--policy.judge``, ``--policy.skew.avoid``,
``lerobot-bgr calibrate --judge``), and :func:`check_rule` gives every rule the same checks and messages. The
module imports no torch (the masks only use tensor operators), so a CLI parser can list the names cheaply;
:func:`lerobot_bgr.monitor.judge_mask` and :func:`lerobot_bgr.skew.remember_mask` apply them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torch import Tensor

MaskFn = Callable[["Tensor", "Tensor", "float | None"], "Tensor | None"]  # (grasped, lag, obstruction_lag) -> mask

# alpha: the false-trigger rate a calibration states by default -- the chance that the monitor cuts a new
# successful attempt of the base. `calibrate`, `bundle --calibration` and every benchmark preset but the
# pre-registered strong ones use it (docs/deployment.md, "Will BGR hurt my policy?"); torch-free, for the CLI
DEFAULT_FALSE_TRIGGER_RATE = 0.1


@dataclass(frozen=True)
class Rule:
    """One named rule: its mask, what it needs from the robot's declaration, and what it means."""

    mask: MaskFn
    doc: str
    needs_gripper: bool = False  # it reads ``grasped``: the action space needs a gripper dim
    needs_obstruction_lag: bool = False  # it reads ``lag``: --policy.action_space.obstruction_lag must be set


def check_rule(table: dict[str, Rule], name: str, flag: str, *, has_gripper=None, obstruction_lag=...) -> Rule:
    """The rule ``name`` of ``table``, refused with a message naming ``flag`` where it is unknown or lacks
    what it reads (``has_gripper`` None, ``obstruction_lag`` left out: not known yet, not checked)."""
    if name not in table:
        raise ValueError(f"{flag} must be one of {', '.join(table)}, got {name!r}")
    rule = table[name]
    known = obstruction_lag is not ...
    if known and rule.needs_obstruction_lag and not (obstruction_lag is not None and obstruction_lag > 0):
        raise ValueError(
            f"{flag}={name} needs --policy.action_space.obstruction_lag > 0 (state units, e.g. m), "
            f"got {obstruction_lag}"
        )
    if rule.needs_gripper and has_gripper is False:
        raise ValueError(f"{flag}={name} needs a gripper dim in the action space, to tell when a grasp began")
    return rule


# Which steps of an attempt the progress test may trigger at (name -> rule, see :mod:`lerobot_bgr.rules`).
JUDGE_RULES: dict[str, Rule] = {
    "always": Rule(lambda grasped, lag, olag: None, "every step (the paper)"),
    "before_grasp": Rule(
        lambda grasped, lag, olag: ~grasped,
        "only until the attempt commands a grasp, leaving a failed grasp to the base's own re-grasp: BGR recovers "
        "only attempts whose approach stalls (beyond the paper, docs/decisions.md)",
        needs_gripper=True,
    ),
    "before_grasp_or_obstructed": Rule(
        lambda grasped, lag, olag: ~grasped | (lag > olag),
        "before_grasp, and after the grasp once the robot has lagged its commands by obstruction_lag (something "
        "holds it back, e.g. a blocked handle; beyond the paper)",
        needs_gripper=True,
        needs_obstruction_lag=True,
    ),
    "never": Rule(
        lambda grasped, lag, olag: grasped & ~grasped,
        "nowhere: the monitor scores every step and its telemetry shows where it would have triggered (upper bound "
        "below threshold), but it never cuts an attempt, so the base acts unchanged: a shadow run, e.g. to measure "
        "the false-trigger rate on your own robot before deploying (beyond the paper)",
    ),
}

# Which detected failures enter the avoidance set (name -> rule, see :mod:`lerobot_bgr.rules`): "all" (the
# paper's Algorithm 1) or, beyond it, only those that look like a failed strategy rather than a failed execution
# of one (docs/decisions.md). The others are retried without being avoided: the same strategy may work on
# another draw.
AVOID_RULES: dict[str, Rule] = {
    "all": Rule(lambda grasped, lag, olag: None, "every detected failure (the paper)"),
    "before_grasp": Rule(
        lambda grasped, lag, olag: ~grasped,
        "attempts cut before they commanded a grasp (the approach failed)",
        needs_gripper=True,
    ),
    "obstructed": Rule(
        lambda grasped, lag, olag: lag > olag,
        "attempts in which the robot lagged its commanded position by more than obstruction_lag (something held "
        "it back, e.g. a blocked handle)",
        needs_obstruction_lag=True,
    ),
}
