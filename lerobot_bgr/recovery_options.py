"""How the robot is driven home after a trigger: the options of both recoveries, and the one that builds either.

``BGRConfig.recovery`` is a :class:`RecoveryOptions` (flags ``--policy.recovery.*``, which its messages name);
:meth:`RecoveryOptions.build` makes the :class:`~lerobot_bgr.closed_loop.ClosedLoopRecovery` (default) or the
open-loop :class:`~lerobot_bgr.recovery.RetractRecovery` for an action space, so no caller repeats the mapping.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from lerobot_bgr.action_space import ActionSpace
from lerobot_bgr.closed_loop import ClosedLoopRecovery
from lerobot_bgr.recovery import RetractRecovery

RECOVERY_MODES = ("closed_loop", "open_loop")
# Closed-loop bounds per unit: metres for end-effector kinds, radians for joints.
CLOSED_LOOP_DEFAULTS = {
    "ee": {"max_step": 0.02, "tolerance": 0.01, "max_tracking_error": 0.05},
    "joint": {"max_step": 0.05, "tolerance": 0.03, "max_tracking_error": 0.25},
}


@dataclass
class RecoveryOptions:
    """How the robot is driven home after a trigger (closed loop by default; see lerobot_bgr.closed_loop)."""

    mode: str = "closed_loop"  # or "open_loop": the fixed retract plan of earlier versions (absolute_ee only)
    home_position: tuple[float, ...] | None = None  # state units; None: the demos' mean start state
    home_rotation: tuple[float, ...] | None = None  # axis-angle (absolute_ee with rotation); None: keep it
    lift_height: float = 0.10  # retreat along the lift axis before going home (EE kinds with a lift axis)
    open_steps: int = 5  # steps holding still while the gripper opens (only if it was commanded closed)
    settle_steps: int = 5  # steps holding the home pose once reached
    # closed loop (None: 0.02 / 0.01 / 0.05 m for end-effector kinds, 0.05 / 0.03 / 0.25 rad for joints)
    max_step: float | None = None  # largest commanded move per step
    tolerance: float | None = None  # home is reached within this distance
    max_tracking_error: float | None = None  # the robot is "not following" beyond this lag ...
    tracking_patience: int = 5  # ... for this many steps in a row: abort (outcome "blocked")
    max_steps: int = 100  # give up after this many steps (outcome "budget")
    # beyond the paper (EE kinds with a lift axis, either mode): after each full recovery the next
    # local_retries ones are local re-grasps -- open, lift local_lift_height over the failed attempt, retry
    # from there (0, the paper's: every recovery goes home; docs/decisions.md, "A recovery that fits the failure")
    local_retries: int = 0
    local_lift_height: float = 0.05
    # open loop
    lift_steps: int = 15
    home_steps: int = 20

    def validate(self) -> None:
        if self.mode not in RECOVERY_MODES:
            raise ValueError(f"--policy.recovery.mode must be one of {RECOVERY_MODES}, got {self.mode!r}")
        for name in ("lift_height", "open_steps", "settle_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"--policy.recovery.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("max_step", "tolerance", "max_tracking_error"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"--policy.recovery.{name} must be > 0, got {v}")
        if self.local_retries < 0:
            raise ValueError(f"--policy.recovery.local_retries must be >= 0, got {self.local_retries}")
        if self.local_retries and not self.local_lift_height > 0:
            raise ValueError(f"--policy.recovery.local_lift_height must be > 0, got {self.local_lift_height}")
        for name in ("tracking_patience", "max_steps", "lift_steps", "home_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"--policy.recovery.{name} must be >= 1, got {getattr(self, name)}")
        if self.home_rotation is not None and len(self.home_rotation) != 3:
            raise ValueError(f"--policy.recovery.home_rotation must have 3 values, got {list(self.home_rotation)}")

    def closed_loop_bounds(self, space: ActionSpace) -> dict[str, float]:
        unit = CLOSED_LOOP_DEFAULTS["joint" if space.kind == "joint_position" else "ee"]
        return {k: unit[k] if getattr(self, k) is None else float(getattr(self, k)) for k in unit}

    def build(self, num_envs: int, space: ActionSpace, home: Tensor | None = None):
        """The recovery these options describe, for ``num_envs`` envs acting in ``space``; ``home`` (state units)
        None: closed loop, each episode's own start; open loop, stay lifted."""
        self.validate()
        if self.local_retries and space.lift_axis is None:
            raise ValueError(
                f"--policy.recovery.local_retries={self.local_retries} lifts along the action space's lift axis, "
                f"and these {space.kind} actions have none (set --policy.action_space.lift_axis, or local_retries=0)"
            )
        common = dict(
            home_rotation=self.home_rotation,
            lift_height=self.lift_height if space.lift_axis is not None else 0.0,
            open_steps=self.open_steps if space.gripper is not None else 0,
            settle_steps=self.settle_steps,
            local_retries=self.local_retries,
            local_lift_height=self.local_lift_height,
        )
        if self.mode == "open_loop":
            return RetractRecovery.for_space(
                num_envs, space, home_position=home, lift_steps=self.lift_steps, home_steps=self.home_steps, **common
            )
        return ClosedLoopRecovery(
            num_envs,
            space,
            home_position=home,
            tracking_patience=self.tracking_patience,
            max_steps=self.max_steps,
            **common,
            **self.closed_loop_bounds(space),
        )
