"""The open-loop retract and the recovery interface, per env and batched.

The paper leaves the recovery open ("as simple as lifting the end-effector away from the object",
Section 3.4). :class:`RetractRecovery` is that retract: open the gripper, lift, go to a home pose, all as
absolute end-effector targets in the env's raw action space. :class:`Recovery` is what the step loop asks of
it and of :class:`~lerobot_bgr.closed_loop.ClosedLoopRecovery`: both start from the observed state and the
last action, and both are stepped with the observed state, so the loop never asks which one it holds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import torch
from torch import Tensor

from lerobot_bgr.batch import env_index
from lerobot_bgr.rotations import quat_slerp, quat_to_rotvec, rotvec_to_quat

if TYPE_CHECKING:
    from lerobot_bgr.action_space import ActionSpace


class Recovery(Protocol):
    """What the step loop asks of a recovery, per env."""

    num_envs: int
    outcomes: list[str | None]  # per env: how its last recovery ended (None: not known)

    @property
    def active(self) -> Tensor: ...  # [num_envs] bool: still recovering

    def track(self, state: Tensor, env_ids=None) -> None: ...  # the acting envs' observed states

    def start(self, env_ids, state: Tensor, last_action: Tensor | None = None) -> None: ...

    def next_action(self, env_ids, state: Tensor) -> Tensor: ...

    def cancel(self, env_ids=None) -> None: ...


class LocalRetries:
    """Which recoveries are local re-grasps (beyond the paper): after each full recovery the next ``n`` are, per
    env; a new episode (:meth:`reset`) starts with ``n`` again. ``n = 0``: none, the paper's."""

    def __init__(self, num_envs: int, n: int, lift_height: float) -> None:
        if n < 0:
            raise ValueError(f"local_retries must be >= 0, got {n}")
        if n and not lift_height > 0:
            raise ValueError(f"local_lift_height must be > 0, got {lift_height}")
        self.n, self.lift_height = int(n), float(lift_height)
        self._left = torch.full((num_envs,), self.n, dtype=torch.long)

    def take(self, ids: Tensor) -> Tensor:
        """``[len(ids)]`` bool: is the recovery starting now for each listed env a local one."""
        local = self._left[ids] > 0
        self._left[ids] = torch.where(local, self._left[ids] - 1, self.n)
        return local

    def reset(self, ids: Tensor) -> None:
        self._left[ids] = self.n


@dataclass(frozen=True)
class ActionLayout:
    """Where the parts of an absolute end-effector action live: ``[pos(3), rotvec(3), gripper]`` by default.

    ``lift_axis`` is the index *within the position span* that "up" is (z); ``None`` for planar robots.
    """

    action_dim: int = 7
    position: tuple[int, int] = (0, 3)
    rotation: tuple[int, int] | None = (3, 6)
    gripper: int | None = 6
    gripper_open: float = -1.0
    lift_axis: int | None = 2

    @property
    def position_dim(self) -> int:
        return self.position[1] - self.position[0]

    def __post_init__(self) -> None:
        spans = [self.position] + ([self.rotation] if self.rotation else [])
        for lo, hi in spans:
            if not 0 <= lo < hi <= self.action_dim:
                raise ValueError(f"slice ({lo}, {hi}) is out of range for action_dim={self.action_dim}")
        if self.lift_axis is not None and not 0 <= self.lift_axis < self.position_dim:
            raise ValueError(f"lift_axis {self.lift_axis} is outside the position span {self.position}")
        if self.rotation is not None and self.rotation[1] - self.rotation[0] != 3:
            raise ValueError(f"rotation must span 3 dims (axis-angle), got {self.rotation}")
        if self.gripper is not None and not 0 <= self.gripper < self.action_dim:
            raise ValueError(f"gripper index {self.gripper} is out of range for action_dim={self.action_dim}")


class RetractRecovery:
    """Open, lift by ``lift_height``, then move to the home pose over ``home_steps``; per env.

    ``home_position`` / ``home_rotation`` (axis-angle) of ``None`` keep the lifted position / current
    orientation. Phases run in order: ``open_steps`` (only for envs whose gripper is closed), ``lift_steps``,
    ``home_steps``, ``settle_steps`` holding the home pose.

    Beyond the paper, ``local_retries`` > 0: after each full retract the next ``local_retries`` are local
    re-grasps — open, lift by ``local_lift_height`` over where the attempt failed, hold ``settle_steps``, no
    home phase (see :mod:`lerobot_bgr.closed_loop` for why).
    """

    def __init__(
        self,
        num_envs: int,
        layout: ActionLayout | None = None,
        *,
        lift_height: float = 0.10,
        home_position: Sequence[float] | None = None,
        home_rotation: Sequence[float] | None = None,
        open_steps: int = 5,
        lift_steps: int = 15,
        home_steps: int = 20,
        settle_steps: int = 5,
        local_retries: int = 0,
        local_lift_height: float = 0.05,
        space: ActionSpace | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        for name, value in [("open_steps", open_steps), ("settle_steps", settle_steps)]:
            if value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        for name, value in [("lift_steps", lift_steps), ("home_steps", home_steps)]:
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if lift_height < 0:
            raise ValueError(f"lift_height must be >= 0, got {lift_height}")
        self.layout = layout or ActionLayout()
        if home_rotation is not None and self.layout.rotation is None:
            raise ValueError("home_rotation given but the action layout has no rotation dims")
        self.num_envs = num_envs
        self.lift_height = float(lift_height)
        if lift_height > 0 and self.layout.lift_axis is None:
            raise ValueError("lift_height > 0 needs an action layout with a lift_axis")
        self.home_position = None if home_position is None else torch.as_tensor(home_position, dtype=torch.float32)
        self.home_rotation = None if home_rotation is None else torch.as_tensor(home_rotation, dtype=torch.float32)
        pdim = self.layout.position_dim
        for name, v, dim in [("home_position", self.home_position, pdim), ("home_rotation", self.home_rotation, 3)]:
            if v is not None and v.shape != (dim,):
                raise ValueError(f"{name} must have {dim} values, got shape {tuple(v.shape)}")
        self.open_steps, self.lift_steps = open_steps, lift_steps
        self.home_steps, self.settle_steps = home_steps, settle_steps
        self.max_len = open_steps + lift_steps + home_steps + settle_steps
        self.local = LocalRetries(num_envs, local_retries, local_lift_height)
        if local_retries and self.layout.lift_axis is None:
            raise ValueError("local re-grasps lift along the lift axis; this action layout has none")
        self.space = space
        self.outcomes: list[str | None] = [None] * num_envs  # an open-loop plan does not observe how it ended
        self._plan = torch.zeros(num_envs, self.max_len, self.layout.action_dim)
        self._length = torch.zeros(num_envs, dtype=torch.long)
        self._cursor = torch.zeros(num_envs, dtype=torch.long)

    @classmethod
    def for_space(cls, num_envs: int, space: ActionSpace, **kwargs) -> RetractRecovery:
        """A retract in ``space``'s absolute end-effector actions, started from observed states (:meth:`start`)."""
        if space.kind != "absolute_ee":
            raise ValueError(
                f"the open-loop retract commands absolute end-effector targets; {space.kind} actions need the "
                f"closed-loop recovery"
            )
        layout = ActionLayout(
            action_dim=space.action_dim,
            position=(min(space.position), max(space.position) + 1),
            rotation=space.rotation,
            gripper=space.gripper,
            gripper_open=space.gripper_open,
            lift_axis=space.lift_axis,
        )
        if list(space.position) != list(range(layout.position[0], layout.position[1])):
            raise ValueError(f"open-loop recovery needs contiguous position dims, got {space.position}")
        return cls(num_envs, layout, space=space, **kwargs)

    @property
    def active(self) -> Tensor:
        """``[num_envs]`` bool: which envs still have recovery actions to execute."""
        return self._cursor < self._length

    @property
    def remaining(self) -> Tensor:
        return self._length - self._cursor

    def track(self, state: Tensor, env_ids=None) -> None:
        """An open-loop plan reads nothing while the robot acts."""

    def start(self, env_ids, state: Tensor, last_action: Tensor | None = None) -> None:
        """Plan the retract of the listed envs from their observed ``state`` (``[n, S]``) and last action: the
        observed end-effector position, the observed rotation (else the last commanded one) and whether the
        gripper was commanded closed. Needs the :class:`ActionSpace` (:meth:`for_space`)."""
        sp = self.space
        if sp is None:
            raise ValueError("start() reads observed states through an ActionSpace: build with for_space(), or plan()")
        state = torch.as_tensor(state).float()
        rot = None
        if sp.rotation is not None:
            rot = sp.observed_rotation(state)
            if rot is None:
                rot = last_action[:, sp.rotation[0] : sp.rotation[1]] if last_action is not None else None
                rot = torch.zeros(len(state), 3) if rot is None else rot
        self.plan(env_ids, sp.observed_position(state), rot, sp.gripper_closed(last_action))

    def plan(
        self, env_ids, eef_pos: Tensor, eef_rot: Tensor | None = None, gripper_closed: Tensor | None = None
    ) -> None:
        """Plan the retract of the listed envs from their current pose (``[n, position_dim]``, ``[n, 3]``)."""
        ids = env_index(env_ids, self.num_envs, self._plan.device)
        n = ids.numel()
        pdim = self.layout.position_dim
        eef_pos = torch.as_tensor(eef_pos, dtype=torch.float32).reshape(-1, pdim)
        if eef_pos.shape[0] != n:
            raise ValueError(f"eef_pos holds {eef_pos.shape[0]} poses for {n} envs")
        if not torch.isfinite(eef_pos).all():
            raise ValueError("eef_pos contains NaN or inf")
        lay = self.layout
        if lay.rotation is not None:
            if eef_rot is None:
                raise ValueError("eef_rot is required: the action layout has rotation dims")
            eef_rot = torch.as_tensor(eef_rot, dtype=torch.float32).reshape(-1, 3)
            if eef_rot.shape[0] != n or not torch.isfinite(eef_rot).all():
                raise ValueError(f"eef_rot must be finite with one rotation vector per env ({n})")
        closed = (
            torch.ones(n, dtype=torch.bool)
            if gripper_closed is None
            else torch.as_tensor(gripper_closed, dtype=torch.bool).reshape(n)
        )

        local = self.local.take(ids)
        lifted = eef_pos.clone()
        if self.layout.lift_axis is not None:
            lifted[:, self.layout.lift_axis] += torch.where(local, self.local.lift_height, self.lift_height)
        home = lifted if self.home_position is None else self.home_position.expand(n, pdim).clone()
        home[local] = lifted[local]  # a local re-grasp ends over the failure

        def ramp(steps: int) -> Tensor:  # fractions 1/steps .. 1, shape [1, steps, 1]
            return (torch.arange(1, steps + 1, dtype=torch.float32) / steps).view(1, steps, 1)

        pos = torch.cat(
            [
                eef_pos.unsqueeze(1).expand(n, self.open_steps, pdim),
                eef_pos.unsqueeze(1) + ramp(self.lift_steps) * (lifted - eef_pos).unsqueeze(1),
                lifted.unsqueeze(1) + ramp(self.home_steps) * (home - lifted).unsqueeze(1),
                home.unsqueeze(1).expand(n, self.settle_steps, pdim),
            ],
            dim=1,
        )
        plan = torch.zeros(n, self.max_len, lay.action_dim)
        plan[..., lay.position[0] : lay.position[1]] = pos
        if lay.rotation is not None:
            rot = eef_rot.unsqueeze(1).expand(n, self.max_len, 3).clone()
            if self.home_rotation is not None and not local.all():
                q0 = rotvec_to_quat(eef_rot).unsqueeze(1)
                q1 = rotvec_to_quat(self.home_rotation).expand(n, 4).unsqueeze(1)
                start = self.open_steps + self.lift_steps
                rot[:, start : start + self.home_steps] = quat_to_rotvec(quat_slerp(q0, q1, ramp(self.home_steps)))
                rot[:, start + self.home_steps :] = self.home_rotation
                rot[local] = eef_rot[local].unsqueeze(1)  # a local re-grasp keeps its orientation
            plan[..., lay.rotation[0] : lay.rotation[1]] = rot
        if lay.gripper is not None:
            plan[..., lay.gripper] = lay.gripper_open
        # a local re-grasp has no home phase: its settle follows the lift
        length = torch.full((n,), self.max_len, dtype=torch.long)
        drop = local.nonzero().flatten()
        if drop.numel():
            start = self.open_steps + self.lift_steps
            plan[drop, start : self.max_len - self.home_steps] = plan[drop, start + self.home_steps :].clone()
            length[drop] -= self.home_steps
        # envs whose gripper is already open skip the open phase: shift their plan forward
        skip = (~closed).nonzero().flatten()
        if skip.numel() and self.open_steps:
            plan[skip, : self.max_len - self.open_steps] = plan[skip, self.open_steps :].clone()
        self._plan[ids] = plan
        self._length[ids] = length - torch.where(closed, 0, self.open_steps)
        self._cursor[ids] = 0

    def next_action(self, env_ids=None, state: Tensor | None = None) -> Tensor:
        """The next recovery action of each listed env (``[n, action_dim]``; ``state`` is not read: the plan is
        open loop); advances their cursors."""
        ids = env_index(env_ids, self.num_envs, self._plan.device)
        if not self.active[ids].all():
            idle = ids[~self.active[ids]].tolist()
            raise ValueError(f"envs {idle} are not recovering; call start() or plan() first")
        out = self._plan[ids, self._cursor[ids]]
        self._cursor[ids] += 1
        return out

    def cancel(self, env_ids=None) -> None:
        """Stop the listed envs' retracts; a new episode starts with its local re-grasps again."""
        ids = env_index(env_ids, self.num_envs, self._plan.device)
        self._length[ids] = 0
        self._cursor[ids] = 0
        self.local.reset(ids)
