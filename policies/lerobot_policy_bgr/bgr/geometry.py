"""``BGRConfig.action_space``: how the base's actions relate to the robot, and the check of it against the demos.

It mirrors the core :class:`lerobot_bgr.action_space.ActionSpace`, checks itself in ``validate()`` (called when
the policy is built, so the message reaches the CLI user; draccus hides errors raised while it parses) and
builds the core object once the action and state sizes are known. (The other nested parts, ``recovery`` and
``skew``, are the core's own option types: :class:`lerobot_bgr.recovery_options.RecoveryOptions`,
:class:`lerobot_bgr.skew.SkewOptions`.)

Fields left at ``None`` are derived, so that the common conventions need no flags:

* position dims: the first ``min(3, A)`` action dims for end-effector kinds (2-D planar, 3-D), every action
  dim but the gripper for ``joint_position``; the state's position dims are the same indices;
* rotation: ``(3, 6)`` for 7-D ``absolute_ee`` actions (``[xyz, axis-angle, gripper]``); the state's
  rotation: the same slice when the state starts with the same layout;
* gripper: the action dim the dataset names ``gripper`` (or ``grasp``), else the last dim of 4-D
  (``[xyz, gripper]``) and 7-D end-effector actions; opened by the command the demos start with (recorded by
  the value head), else by -1 for ``absolute_ee`` (robosuite's convention) and +1 for ``delta_ee`` (SO-101's
  ``grasp``, Fetch);
* lift axis: the third position dim (z) when there are three;
* home: the demos' mean start state (recorded by a value head trained by this plugin), else where the
  episode began.

Write ``-1`` (indices) or ``[]`` (spans) to say "none" where a derived default would pick one.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.utils.constants import OBS_STATE

from lerobot_bgr.action_space import ACTION_SPACES, ActionSpace


@dataclass
class ActionSpaceConfig:
    """How the base policy's actions relate to the robot (see the module docstring for derived defaults)."""

    type: str = "absolute_ee"  # absolute_ee | delta_ee | joint_position
    position_dims: tuple[int, ...] | None = None  # action dims: EE position targets / EE deltas / joint targets
    state_key: str = OBS_STATE  # observation holding the observed counterpart
    state_position_dims: tuple[int, ...] | None = None  # its dims, in the order of position_dims
    rotation_dims: tuple[int, ...] | None = None  # absolute_ee: axis-angle target slice (lo, hi); [] = none
    state_rotation_dims: tuple[int, ...] | None = None  # observed orientation slice; [] = use the last command
    gripper_index: int | None = None  # action dim of the gripper; -1 = none
    gripper_open: float | None = None  # the command that opens it
    lift_axis: int | None = None  # index within position_dims that is "up" (EE kinds); -1 = none
    delta_scale: float = 1.0  # delta_ee: position units (m) per action unit
    # how far from gripper_open (action units) a command counts as a grasp (telemetry, the gate's single-attempt
    # count, skew.avoid and judge "before_grasp"). None: half the demos' gripper span from the open command (the
    # base's action min / max): 1.0 for robosuite's and Fetch's [-1, 1] command, 0.5 for our SO-101's [0, 1]
    # (1 open); 1.0 where the statistics are not known
    grasp_threshold: float | None = None
    # the lag of the observed position behind the commanded one (state units: metres for end-effector kinds)
    # above which the robot counts as held back (skew.avoid=obstructed, judge=before_grasp_or_obstructed); set it
    # above your robot's lag in free motion (the kept CaddyGrasp base: about 0.03 m). None: not set
    obstruction_lag: float | None = None
    # at build time, compare the demos' action and state ranges (the base's statistics) and refuse a
    # declaration they contradict (e.g. delta actions declared absolute); false turns the check off
    check_ranges: bool = True

    def validate(self) -> None:
        if self.type not in ACTION_SPACES:
            raise ValueError(f"--policy.action_space.type must be one of {ACTION_SPACES}, got {self.type!r}")
        for name in ("rotation_dims", "state_rotation_dims"):
            span = getattr(self, name)
            if span is not None and len(span) not in (0, 2):
                raise ValueError(f"--policy.action_space.{name} must be [lo, hi] or [], got {list(span)}")
        if not self.delta_scale > 0:
            raise ValueError(f"--policy.action_space.delta_scale must be > 0, got {self.delta_scale}")
        if self.grasp_threshold is not None and not self.grasp_threshold > 0:
            raise ValueError(f"--policy.action_space.grasp_threshold must be > 0, got {self.grasp_threshold}")
        if self.obstruction_lag is not None and not self.obstruction_lag > 0:
            raise ValueError(f"--policy.action_space.obstruction_lag must be > 0, got {self.obstruction_lag}")
        if self.type != "delta_ee" and self.delta_scale != 1.0:
            raise ValueError(f"--policy.action_space.delta_scale is only for delta_ee actions, not {self.type}")

    def build(
        self,
        action_dim: int,
        state_dim: int,
        action_names: list[str] | None = None,
        start_action: list[float] | None = None,
        action_range: tuple[list[float], list[float]] | None = None,
    ) -> ActionSpace:
        """The core action space for ``action_dim``-D actions and a ``state_dim``-D ``state_key``.

        ``action_names`` (the dataset's) and ``start_action`` (the demos' mean first action), where known,
        refine the derived defaults: the gripper is the dim named like one, and it opens with the command the
        demos start with; ``action_range`` (the base's action min and max) sets the default grasp threshold."""
        self.validate()
        ee = self.type != "joint_position"
        if action_names is not None and len(action_names) != action_dim:
            action_names = None  # names of another layout: not a reliable guide
        if start_action is not None and len(start_action) != action_dim:
            start_action = None
        gripper = self.gripper_index
        if gripper is None:
            named = [i for i, n in enumerate(action_names or []) if "gripper" in n.lower() or "grasp" in n.lower()]
            if len(named) == 1:
                gripper = named[0]
            else:
                gripper = action_dim - 1 if ee and action_dim in (4, 7) else -1
        position = self.position_dims
        if position is None:
            position = tuple(range(min(3, action_dim))) if ee else tuple(d for d in range(action_dim) if d != gripper)
        position = tuple(position)
        state_position = tuple(position if self.state_position_dims is None else self.state_position_dims)
        rotation = self.rotation_dims
        if rotation is None:
            rotation = (3, 6) if self.type == "absolute_ee" and action_dim == 7 else ()
        state_rotation = self.state_rotation_dims
        if state_rotation is None:
            same_layout = state_position == position and len(rotation) == 2 and state_dim >= rotation[1]
            state_rotation = rotation if same_layout else ()
        lift = self.lift_axis
        if lift is None:
            lift = 2 if ee and len(position) == 3 else -1
        gripper_open = self.gripper_open
        if gripper_open is None and start_action is not None and gripper >= 0:
            gripper_open = float(start_action[gripper])  # grippers start open
        if gripper_open is None:
            gripper_open = 1.0 if self.type == "delta_ee" else -1.0
        threshold = self.grasp_threshold
        if threshold is None:
            threshold = default_grasp_threshold(gripper, float(gripper_open), action_range, action_dim)
        try:
            return ActionSpace(
                self.type,
                action_dim=action_dim,
                state_dim=state_dim,
                position=position,
                state_position=state_position,
                rotation=tuple(rotation) or None,
                state_rotation=tuple(state_rotation) or None,
                gripper=None if gripper < 0 else gripper,
                gripper_open=float(gripper_open),
                lift_axis=None if lift < 0 else lift,
                delta_scale=self.delta_scale,
                grasp_threshold=threshold,
            )
        except ValueError as e:
            raise ValueError(
                f"--policy.action_space ({self.type}) does not fit {action_dim}-D actions and the {state_dim}-D "
                f"{self.state_key}: {e}"
            ) from e


def check_ranges(space: ActionSpace, action_stats: dict, state_stats: dict, state_key: str) -> None:
    """Refuse an action space that the demos contradict: absolute targets (end-effector or joint) must span
    roughly the range the robot was observed in (within a factor 4, centred inside it), and the scaled
    deltas of ``delta_ee`` must be small steps (each at most a quarter of the observed range), per dim."""
    if not {"min", "max"} <= set(action_stats) or not {"min", "max"} <= set(state_stats):
        return
    import torch

    amin, amax = (torch.as_tensor(action_stats[k]).float()[list(space.position)] for k in ("min", "max"))
    smin, smax = (torch.as_tensor(state_stats[k]).float()[list(space.state_position)] for k in ("min", "max"))
    s_width = (smax - smin).clamp_min(1e-6)
    for i, (a, s) in enumerate(zip(space.position, space.state_position, strict=True)):
        a_lo, a_hi, s_lo, s_hi, w = float(amin[i]), float(amax[i]), float(smin[i]), float(smax[i]), float(s_width[i])
        if space.is_delta:
            step = space.delta_scale * max(abs(a_lo), abs(a_hi))
            if step > w / 4 and w > 1e-6:
                raise ValueError(
                    f"action dim {a} moves up to {step:.3g} per step as delta_ee (delta_scale {space.delta_scale}), "
                    f"more than a quarter of the {w:.3g} range observed in {state_key}[{s}]: are these absolute "
                    f"targets (--policy.action_space.type=absolute_ee), or is delta_scale wrong? "
                    f"(--policy.action_space.check_ranges=false skips this check)"
                )
            continue
        centre, a_width = (a_lo + a_hi) / 2, a_hi - a_lo
        if not (s_lo - w / 2 <= centre <= s_hi + w / 2) or not (w / 4 <= a_width <= 4 * w):
            raise ValueError(
                f"action dim {a} spans [{a_lo:.3g}, {a_hi:.3g}] in the demos but {state_key}[{s}] was observed in "
                f"[{s_lo:.3g}, {s_hi:.3g}]: these do not look like {space.kind} targets of that state dim. Deltas? "
                f"(--policy.action_space.type=delta_ee) Other state dims? (--policy.action_space.state_position_dims) "
                f"(--policy.action_space.check_ranges=false skips this check)"
            )


def default_grasp_threshold(
    gripper: int, gripper_open: float, action_range: tuple[list[float], list[float]] | None, action_dim: int
) -> float:
    """Half the demos' gripper span from its open command, so that "a grasp" means "past halfway to closed"
    whatever the gripper's units: a fixed 1.0 suits a [-1, 1] command but on a [0, 1] one (SO-101: 1 open, 0
    closed) only a command at or past exactly 0 counts, and a policy's closed command hovering about 0 crosses it
    many times per grasp. 1.0 without a gripper or statistics."""
    if gripper < 0 or action_range is None:
        return 1.0
    lo, hi = (list(map(float, r)) for r in action_range)
    if len(lo) != action_dim or len(hi) != action_dim:
        return 1.0
    span = max(abs(hi[gripper] - gripper_open), abs(lo[gripper] - gripper_open))
    return span / 2 if span > 0 else 1.0
