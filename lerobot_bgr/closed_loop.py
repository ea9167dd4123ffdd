"""Closed-loop recovery: drive the robot home by reading where it is at every step, in any action space.

The paper's recovery is "as simple as lifting the end-effector away from the object" (Section 3.4). An
open-loop plan (:class:`~lerobot_bgr.recovery.RetractRecovery`) assumes the commanded targets are reached;
with delta or joint actions that assumption is meaningless, and even with absolute targets the arm can end
short of home. This recovery instead commands, every step, a bounded move from the *observed* position
towards the next waypoint, until the robot is within ``tolerance`` of home:

1. open the gripper (only if it was commanded closed), holding the position;
2. retreat: lift by ``lift_height`` along the action space's lift axis (end-effector kinds), or retrace the
   attempt's own path backwards (joint space, where "up" needs forward kinematics and a straight joint
   interpolation can sweep through the object);
3. go home (position and, for absolute end-effector actions with rotation, orientation);
4. hold home for ``settle_steps``.

Beyond the paper, ``local_retries`` > 0 makes the first ``local_retries`` recoveries after each full one
*local* (end-effector kinds with a lift axis): open, lift by ``local_lift_height`` above where the attempt
failed, hold there, and hand back to the base — a re-grasp from just above the object instead of from home.
From home every sampled chunk starts alike and the base commits to a grasp later, so skew barely separates
candidates (docs/decisions.md); from above the failed grasp the very next chunk decides where to grasp, and
skew can steer it away from the remembered failure. The sideways shift of a re-grasp is left to skew.

It is bounded: every command moves at most ``max_step`` (position units) from the observed position; it
gives up after ``max_steps`` (outcome ``"budget"``); and it aborts when the robot stops following its
commands for ``tracking_patience`` steps in a row (tracking error above ``max_tracking_error``; outcome
``"blocked"``): an invisible barrier stops the gripper, and a closed loop must not push into it for its
whole budget. The outcome of each finished recovery is kept per env for telemetry.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from lerobot_bgr.action_space import ActionSpace
from lerobot_bgr.batch import env_index
from lerobot_bgr.recovery import LocalRetries
from lerobot_bgr.rotations import quat_slerp, quat_to_rotvec, rotvec_to_quat

OUTCOMES: tuple[str, ...] = ("home", "local", "budget", "blocked")
_IDLE, _OPEN, _RETREAT, _HOME, _SETTLE = range(5)


def _rotvec_angle_between(a: Tensor, b: Tensor) -> Tensor:
    qa, qb = rotvec_to_quat(a), rotvec_to_quat(b)
    return 2 * (qa * qb).sum(-1).abs().clamp(max=1.0).acos()


class ClosedLoopRecovery:
    """Per-env closed-loop recovery over an :class:`ActionSpace` (see the module docstring).

    ``home_position`` (``[P]`` or ``[E, P]``, state units) of ``None`` means "where this env's episode
    started" (its first observed position, see :meth:`track`); ``home_rotation`` of ``None`` keeps the
    orientation. The attempt path that joint-space recoveries retrace is recorded by :meth:`track`.
    """

    def __init__(
        self,
        num_envs: int,
        space: ActionSpace,
        *,
        home_position: Sequence[float] | Tensor | None = None,
        home_rotation: Sequence[float] | None = None,
        lift_height: float = 0.10,
        open_steps: int = 5,
        settle_steps: int = 5,
        max_step: float = 0.02,
        max_rotation_step: float = 0.1,
        tolerance: float = 0.01,
        rotation_tolerance: float = 0.05,
        max_steps: int = 100,
        max_tracking_error: float = 0.05,
        tracking_patience: int = 5,
        path_capacity: int = 400,
        local_retries: int = 0,
        local_lift_height: float = 0.05,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        for name, v in [("open_steps", open_steps), ("settle_steps", settle_steps), ("lift_height", lift_height)]:
            if v < 0:
                raise ValueError(f"{name} must be >= 0, got {v}")
        for name, v in [
            ("max_step", max_step),
            ("max_rotation_step", max_rotation_step),
            ("tolerance", tolerance),
            ("rotation_tolerance", rotation_tolerance),
            ("max_tracking_error", max_tracking_error),
        ]:
            if not v > 0:
                raise ValueError(f"{name} must be > 0, got {v}")
        for name, v in [("max_steps", max_steps), ("tracking_patience", tracking_patience), ("path", path_capacity)]:
            if v < 1:
                raise ValueError(f"{name} must be >= 1, got {v}")
        self.local = LocalRetries(num_envs, local_retries, local_lift_height)
        if local_retries and space.lift_axis is None:
            raise ValueError(
                f"local re-grasps lift along the action space's lift axis; {space.kind} actions here have none "
                f"(set local_retries=0)"
            )
        if lift_height > 0 and space.lift_axis is None and space.kind != "joint_position":
            raise ValueError("lift_height > 0 needs an action space with a lift axis (or set lift_height=0)")
        if home_rotation is not None and space.rotation is None:
            raise ValueError("home_rotation given but the action space has no rotation dims")
        self.num_envs, self.space = num_envs, space
        p = space.position_dim
        self.home = torch.full((num_envs, p), float("nan"))
        if home_position is not None:
            home = torch.as_tensor(home_position, dtype=torch.float32)
            if home.shape not in ((p,), (num_envs, p)):
                raise ValueError(f"home_position must have {p} values (one per position dim), got {tuple(home.shape)}")
            self.home[:] = home
        self._fixed_home = home_position is not None
        self.home_rotation = None if home_rotation is None else torch.as_tensor(home_rotation, dtype=torch.float32)
        if self.home_rotation is not None and self.home_rotation.shape != (3,):
            raise ValueError(f"home_rotation must have 3 values (axis-angle), got {tuple(self.home_rotation.shape)}")
        self.lift_height, self.open_steps, self.settle_steps = float(lift_height), open_steps, settle_steps
        self.max_step, self.max_rotation_step = float(max_step), float(max_rotation_step)
        self.tolerance, self.rotation_tolerance = float(tolerance), float(rotation_tolerance)
        self.max_steps, self.max_tracking_error = max_steps, float(max_tracking_error)
        self.tracking_patience = tracking_patience
        self._local = torch.zeros(num_envs, dtype=torch.bool)  # is the current recovery a local re-grasp
        self._goal = torch.zeros(num_envs, p)  # where the current recovery ends: home, or above the failure

        self._phase = torch.zeros(num_envs, dtype=torch.long)
        self._count = torch.zeros(num_envs, dtype=torch.long)  # steps in the current phase
        self._total = torch.zeros(num_envs, dtype=torch.long)  # steps in the current recovery
        self._off_track = torch.zeros(num_envs, dtype=torch.long)
        self._target = torch.zeros(num_envs, p)  # the position commanded at the last step
        self._hold = torch.zeros(num_envs, space.action_dim)  # the action before the trigger (undriven dims)
        self._rot = torch.zeros(num_envs, 3)
        self._waypoints: list[Tensor] = [torch.zeros(0, p) for _ in range(num_envs)]
        self._next_wp = torch.zeros(num_envs, dtype=torch.long)
        # the current attempt's observed path (joint-space retrace), a ring of path_capacity points per env
        self._path = torch.zeros(num_envs, path_capacity, p)
        self._path_len = torch.zeros(num_envs, dtype=torch.long)
        self.outcomes: list[str | None] = [None] * num_envs  # of each env's last finished recovery
        self.steps_taken = torch.zeros(num_envs, dtype=torch.long)  # ... and how long it took

    # ----------------------------------------------------------------------------------------- state
    @property
    def active(self) -> Tensor:
        return self._phase != _IDLE

    def track(self, state: Tensor, env_ids=None) -> None:
        """Record the listed (acting, not recovering) envs' observed positions: the attempt's path, and the
        episode's first position as home where no home was given."""
        ids = env_index(env_ids, self.num_envs, self._phase.device)
        if not ids.numel():
            return
        pos = self.space.observed_position(torch.as_tensor(state, dtype=torch.float32).reshape(ids.numel(), -1))
        if not self._fixed_home:
            unset = torch.isnan(self.home[ids]).any(-1)
            self.home[ids[unset]] = pos[unset]
        cap = self._path.shape[1]
        slot = self._path_len[ids] % cap
        self._path[ids, slot] = pos
        self._path_len[ids] += 1

    def start(self, env_ids, state: Tensor, last_action: Tensor | None = None) -> None:
        """Begin the recovery of the listed envs from their observed ``state`` (``[n, S]``) and the action
        executed last (``[n, A]``; for the gripper and the dims this recovery does not drive)."""
        ids = env_index(env_ids, self.num_envs, self._phase.device)
        n, sp = ids.numel(), self.space
        state = torch.as_tensor(state, dtype=torch.float32).reshape(n, -1)
        if not torch.isfinite(state).all():
            raise ValueError("state contains NaN or inf at the start of a recovery")
        pos = sp.observed_position(state)
        hold = torch.zeros(n, sp.action_dim) if last_action is None else torch.as_tensor(last_action).float()
        if last_action is None and not sp.is_delta:
            hold[:, list(sp.position)] = pos
        closed = sp.gripper_closed(hold) if last_action is not None else None
        rot = sp.observed_rotation(state)
        if rot is None and sp.rotation is not None:
            rot = hold[:, sp.rotation[0] : sp.rotation[1]]
        self._local[ids] = self.local.take(ids)
        for j, e in enumerate(ids.tolist()):
            local = bool(self._local[e])
            self._waypoints[e] = self._retreat_path(e, pos[j], self.local.lift_height if local else None)
            if torch.isnan(self.home[e]).any():  # never tracked: recover to where the robot is, lifted
                self.home[e] = self._waypoints[e][-1] if len(self._waypoints[e]) else pos[j]
            self._goal[e] = self._waypoints[e][-1] if local else self.home[e]
            opens = sp.gripper is not None and self.open_steps > 0 and (closed is None or bool(closed[j]))
            self._phase[e] = _OPEN if opens else _RETREAT
        self._count[ids] = 0
        self._total[ids] = 0
        self._off_track[ids] = 0
        self._next_wp[ids] = 0
        self._target[ids] = pos
        self._hold[ids] = hold
        if rot is not None:
            self._rot[ids] = rot.float()
        for e in ids.tolist():
            self.outcomes[e] = None
        self._path_len[ids] = 0  # the next attempt records its own path

    def _retreat_path(self, e: int, pos: Tensor, lift: float | None = None) -> Tensor:
        sp = self.space
        lift = self.lift_height if lift is None else lift
        if sp.lift_axis is not None:
            if lift == 0:
                return torch.zeros(0, sp.position_dim)
            lifted = pos.clone()
            lifted[sp.lift_axis] += lift
            return lifted.unsqueeze(0)
        if sp.kind != "joint_position":
            return torch.zeros(0, sp.position_dim)
        # joint space: the attempt's own path backwards, resampled so consecutive waypoints are max_step apart
        cap, n = self._path.shape[1], int(self._path_len[e])
        if n == 0:
            return torch.zeros(0, sp.position_dim)
        order = torch.arange(max(0, n - cap), n) % cap
        path = torch.cat([pos.unsqueeze(0), self._path[e, order].flip(0)])
        keep, last = [0], path[0]
        for i in range(1, len(path)):
            if (path[i] - last).norm() >= self.max_step:
                keep.append(i)
                last = path[i]
        return path[keep[1:]] if len(keep) > 1 else torch.zeros(0, sp.position_dim)

    # ------------------------------------------------------------------------------------------ step
    def next_action(self, env_ids, state: Tensor) -> Tensor:
        """The next recovery action (``[n, A]``) of each listed recovering env, from its observed ``state``."""
        ids = env_index(env_ids, self.num_envs, self._phase.device)
        if not self.active[ids].all():
            raise ValueError(f"envs {ids[~self.active[ids]].tolist()} are not recovering; call start() first")
        sp = self.space
        state = torch.as_tensor(state, dtype=torch.float32).reshape(ids.numel(), -1)
        if not torch.isfinite(state).all():
            raise ValueError("state contains NaN or inf during a recovery")
        pos = sp.observed_position(state)
        obs_rot = sp.observed_rotation(state)
        out = torch.zeros(ids.numel(), sp.action_dim)
        for j, e in enumerate(ids.tolist()):
            out[j] = self._step_env(e, pos[j], None if obs_rot is None else obs_rot[j])
        return out

    def _finish(self, e: int, outcome: str) -> None:
        self._phase[e] = _IDLE
        self.outcomes[e] = outcome
        self.steps_taken[e] = self._total[e]

    def _step_env(self, e: int, pos: Tensor, obs_rot: Tensor | None) -> Tensor:
        sp = self.space
        if self._total[e] > 0 and self._phase[e] != _OPEN:
            lag = float((pos - self._target[e]).norm())
            self._off_track[e] = self._off_track[e] + 1 if lag > self.max_tracking_error else 0
        wp, rot = pos, self._rot[e]
        if self._phase[e] == _OPEN:
            if self._count[e] >= self.open_steps:
                self._phase[e], self._count[e] = _RETREAT, 0
            else:
                self._count[e] += 1
                wp = self._target[e]  # hold where the gripper opens
        if self._phase[e] == _RETREAT:
            wps = self._waypoints[e]
            while self._next_wp[e] < len(wps) and (pos - wps[self._next_wp[e]]).norm() < max(
                self.tolerance, self.max_step
            ):
                self._next_wp[e] += 1
            if self._next_wp[e] >= len(wps):
                self._phase[e], self._count[e] = _HOME, 0
            else:
                wp = wps[self._next_wp[e]]
        if self._phase[e] == _HOME:
            wp = self._goal[e]
            rot = self._rot[e] if self._local[e] else self._rotate_home(e, obs_rot)
            near = (pos - wp).norm() < self.tolerance
            turned = (
                self.home_rotation is None
                or bool(self._local[e])
                or (
                    _rotvec_angle_between(self._rot[e] if obs_rot is None else obs_rot, self.home_rotation)
                    < self.rotation_tolerance
                )
            )
            if near and turned:
                self._phase[e], self._count[e] = _SETTLE, 0
        if self._phase[e] == _SETTLE:
            wp = self._goal[e]
            if self._count[e] >= self.settle_steps:
                self._finish(e, "local" if self._local[e] else "home")
            self._count[e] += 1
        self._total[e] += 1
        if self._phase[e] != _IDLE:
            if self._off_track[e] >= self.tracking_patience:
                self._finish(e, "blocked")
            elif self._total[e] >= self.max_steps:
                self._finish(e, "budget")
        step = wp - pos
        norm = float(step.norm())
        target = pos + (step * (self.max_step / norm) if norm > self.max_step else step)
        self._target[e] = target
        return sp.command(
            target.unsqueeze(0),
            pos.unsqueeze(0),
            self._hold[e].unsqueeze(0),
            rotation=rot.unsqueeze(0) if sp.rotation is not None else None,
            gripper=sp.gripper_open if sp.gripper is not None else None,
        )[0]

    def _rotate_home(self, e: int, obs_rot: Tensor | None) -> Tensor:
        """One bounded step of the orientation towards home (slerp), from the observed orientation if the
        state has one, else from the last commanded one."""
        if self.home_rotation is None or self.space.rotation is None:
            return self._rot[e]
        cur = self._rot[e] if obs_rot is None else obs_rot.float()
        angle = float(_rotvec_angle_between(cur, self.home_rotation))
        frac = 1.0 if angle <= self.max_rotation_step else self.max_rotation_step / angle
        q = quat_slerp(
            rotvec_to_quat(cur).unsqueeze(0), rotvec_to_quat(self.home_rotation).unsqueeze(0), torch.tensor([[frac]])
        )
        self._rot[e] = quat_to_rotvec(q)[0]
        return self._rot[e]

    def cancel(self, env_ids=None) -> None:
        """Stop the listed envs' recoveries and forget their episodes (home where none was given, path, the
        local re-grasps left)."""
        ids = env_index(env_ids, self.num_envs, self._phase.device)
        self._phase[ids] = _IDLE
        self.local.reset(ids)
        self._path_len[ids] = 0
        if not self._fixed_home:
            self.home[ids] = float("nan")
        for e in ids.tolist():
            self.outcomes[e] = None
