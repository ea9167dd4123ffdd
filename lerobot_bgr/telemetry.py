"""One record per env and step: what BGR saw and decided, for rerun, plots and eval reports."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class StepRecord:
    """What BGR saw and did for one env at one control step.

    ``delta_upper_bound`` is NaN until the monitor holds k steps of the current attempt; ``chosen_candidate``
    is -1 and ``min_distance`` NaN at steps where no chunk was sampled (mid-chunk or recovering);
    ``min_distance`` is the chosen chunk's squared clearance from the avoidance set (inf when it is empty).
    ``recovering`` is whether this step's action is a recovery action (true at the trigger step and at the step
    a recovery ended). ``position`` is the observed position BGR judged the step by (the action space's
    position dims, in state units, unscaled): at a trigger, the failure point it remembers.
    """

    env_index: int
    step: int
    value_mean: float
    delta_upper_bound: float
    threshold: float
    triggered: bool
    recovering: bool
    chosen_candidate: int = -1
    min_distance: float = math.nan
    num_avoid: int = 0
    # at the step a closed-loop recovery ended: "home", "local" (a local re-grasp reached its point over the
    # failed attempt), "budget" (step budget spent) or "blocked" (the robot
    # stopped following its commands); "" at every other step
    recovery_outcome: str = ""
    position: tuple[float, ...] = ()
    # whether this attempt (since the episode began or the last recovery) had commanded a grasp before this
    # step (the gripper the action space's grasp_threshold from open; False without a gripper dim): at a
    # trigger, whether the attempt failed before or after it tried to grasp
    grasped: bool = False
    # the largest distance in this attempt, before this step, between a commanded position and the position
    # observed one step later (state units): a robot held back by an obstacle lags its commands
    attempt_lag: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> StepRecord:
        """The inverse of :meth:`to_dict` (JSON gives lists; ``position`` is stored as a tuple)."""
        return cls(**{**d, "position": tuple(d.get("position", ()))})
