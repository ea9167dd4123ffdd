"""What BGR needs to know about a policy's actions: where a chunk takes the robot, and how to command it.

BGR asks two things of an action space (Section 3.4): *where does a candidate chunk go* (the points that
Eq. skew compares with remembered failure states, "in the space of robot proprioception") and *how is the
robot driven home* (the recovery). The answers differ by action convention:

* ``absolute_ee`` — the chosen dims are end-effector targets: the chunk's points are the targets themselves,
  and a recovery command is the next target;
* ``delta_ee`` — the chosen dims are end-effector displacements of ``delta_scale`` position units per action
  unit: the chunk's points are the observed position plus the running sum of the scaled deltas, and a
  recovery command is the (scaled) remaining displacement to the next waypoint;
* ``joint_position`` — the chosen dims are joint targets: the chunk's points are the joint targets (skew in
  joint space), a recovery command is the next joint target. There is no "up" in joint space without
  forward kinematics, so a joint-space recovery retraces the attempt's own path (see ``ClosedLoopRecovery``).

``position`` indexes the action, ``state_position`` the observed state: the same physical quantity, in the
same order, so that a remembered failure state and a predicted point can be compared dim by dim.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

ACTION_SPACES: tuple[str, ...] = ("absolute_ee", "delta_ee", "joint_position")


def _check_dims(name: str, dims: tuple[int, ...], size: int, what: str) -> None:
    if len(set(dims)) != len(dims):
        raise ValueError(f"{name} {dims} repeats a dim")
    bad = [d for d in dims if not 0 <= d < size]
    if bad:
        raise ValueError(f"{name} {dims} out of range for the {size}-D {what}")


@dataclass(frozen=True)
class ActionSpace:
    """One action convention, with the dims BGR reads and writes (see the module docstring).

    ``rotation`` (absolute_ee only) is an axis-angle target span ``(lo, hi)``; ``state_rotation`` says where
    the observed orientation is in the state (same convention), ``None`` when the state has none (then the
    recovery rotates from the last commanded orientation). ``lift_axis`` indexes *within* ``position`` the
    axis that is "up" (end-effector kinds only). ``gripper_open`` is the gripper command that opens it;
    ``grasp_threshold`` how far from it a command counts as a grasp (:meth:`gripper_grasping`).
    """

    kind: str
    action_dim: int
    state_dim: int
    position: tuple[int, ...]
    state_position: tuple[int, ...]
    rotation: tuple[int, int] | None = None
    state_rotation: tuple[int, int] | None = None
    gripper: int | None = None
    gripper_open: float = -1.0
    lift_axis: int | None = None
    delta_scale: float = 1.0
    grasp_threshold: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ACTION_SPACES:
            raise ValueError(f"action space must be one of {ACTION_SPACES}, got {self.kind!r}")
        if self.action_dim < 1 or self.state_dim < 1:
            raise ValueError(f"action_dim and state_dim must be >= 1, got {self.action_dim}, {self.state_dim}")
        if not self.position:
            raise ValueError("position dims must name at least one action dim")
        _check_dims("position dims", self.position, self.action_dim, "actions")
        _check_dims("state position dims", self.state_position, self.state_dim, "state")
        if len(self.position) != len(self.state_position):
            raise ValueError(
                f"position dims {self.position} (actions) and state position dims {self.state_position} (state) "
                f"must have the same length: BGR compares a chunk's points with observed states dim by dim"
            )
        used = set(self.position)
        if self.rotation is not None:
            if self.kind != "absolute_ee":
                raise ValueError(f"rotation dims are only supported for absolute_ee actions, not {self.kind}")
            lo, hi = self.rotation
            if hi - lo != 3 or not 0 <= lo < hi <= self.action_dim:
                raise ValueError(f"rotation dims {self.rotation} must be a 3-D axis-angle slice of the actions")
            if used & set(range(lo, hi)):
                raise ValueError(f"rotation dims {self.rotation} overlap the position dims {self.position}")
            used |= set(range(lo, hi))
        if self.state_rotation is not None:
            if self.rotation is None:
                raise ValueError("state rotation dims given but the actions have no rotation dims")
            lo, hi = self.state_rotation
            if hi - lo != 3 or not 0 <= lo < hi <= self.state_dim:
                raise ValueError(f"state rotation dims {self.state_rotation} must be a 3-D slice of the state")
        if self.gripper is not None:
            _check_dims("gripper index", (self.gripper,), self.action_dim, "actions")
            if self.gripper in used:
                raise ValueError(f"gripper index {self.gripper} is also a position or rotation dim")
        if self.lift_axis is not None:
            if self.kind == "joint_position":
                raise ValueError("joint_position actions have no lift axis (no 'up' without forward kinematics)")
            if not 0 <= self.lift_axis < len(self.position):
                raise ValueError(f"lift axis {self.lift_axis} is outside the {len(self.position)} position dims")
        if not (self.grasp_threshold > 0 and torch.isfinite(torch.tensor(self.grasp_threshold))):
            raise ValueError(f"grasp threshold must be a finite number > 0, got {self.grasp_threshold}")
        if not (self.delta_scale > 0 and torch.isfinite(torch.tensor(self.delta_scale))):
            raise ValueError(f"delta scale must be a finite number > 0, got {self.delta_scale}")

    @property
    def position_dim(self) -> int:
        return len(self.position)

    @property
    def is_delta(self) -> bool:
        return self.kind == "delta_ee"

    def observed_position(self, state: Tensor) -> Tensor:
        """``[..., S]`` observed states -> ``[..., P]`` the observed counterpart of the position dims."""
        return state[..., list(self.state_position)]

    def observed_rotation(self, state: Tensor) -> Tensor | None:
        if self.state_rotation is None:
            return None
        return state[..., self.state_rotation[0] : self.state_rotation[1]]

    def chunk_points(self, chunks: Tensor, observed: Tensor) -> Tensor:
        """Where each step of each chunk takes the robot: ``chunks[..., H, A]``, ``observed[..., P]`` ->
        ``[..., H, P]`` in the state's units (delta chunks integrate from the observed position)."""
        pos = chunks[..., list(self.position)]
        if not self.is_delta:
            return pos
        return observed.unsqueeze(-2).to(pos) + self.delta_scale * pos.cumsum(-2)

    def command(
        self,
        target: Tensor,
        observed: Tensor,
        hold: Tensor,
        rotation: Tensor | None = None,
        gripper: float | None = None,
    ) -> Tensor:
        """Raw actions ``[n, A]`` that move the position dims towards ``target`` (``[n, P]``) from
        ``observed``; ``hold`` (``[n, A]``, e.g. the last action) fills the dims BGR does not drive
        (absolute kinds; delta kinds send 0 there: no displacement)."""
        act = torch.zeros_like(hold) if self.is_delta else hold.clone()
        pos = (target - observed) / self.delta_scale if self.is_delta else target
        act[:, list(self.position)] = pos.to(act)
        if rotation is not None and self.rotation is not None:
            act[:, self.rotation[0] : self.rotation[1]] = rotation.to(act)
        if gripper is not None and self.gripper is not None:
            act[:, self.gripper] = gripper
        return act

    def gripper_closed(self, action: Tensor | None) -> Tensor | None:
        """``[n]`` bool from the last commanded actions: is the gripper commanded anything but open?"""
        if self.gripper is None or action is None:
            return None
        return (action[:, self.gripper] - self.gripper_open).abs() > 1e-6

    def gripper_grasping(self, action: Tensor) -> Tensor | None:
        """``[n]`` bool: does each action command a grasp, i.e. the gripper ``grasp_threshold`` or more away
        from its open command? (A policy's own gripper outputs are never exactly the open value, so
        :meth:`gripper_closed` would call every one of them closed.) ``None`` without a gripper dim."""
        if self.gripper is None:
            return None
        return (action[:, self.gripper] - self.gripper_open).abs() >= self.grasp_threshold
