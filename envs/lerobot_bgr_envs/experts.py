"""Scripted Franka experts with privileged state: approach above a grasp point, descend, close, lift.

Expert-only behaviour, as the paper's data: no retries, no recovery; a demo that stalls or fails is rejected
by the recorder. Targets are rate-limited (``speed`` m/s at 20 Hz) because the absolute controller overshoots
on large jumps; each phase waits for the arm to converge (or gives up after ``patience`` steps).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from lerobot_bgr_envs.franka_env import topdown_rotvec

DT = 1 / 20
TRAVEL_HEIGHT = 1.08  # world z: 6 cm above the highest caddy barrier, so moving across never touches one


class GraspLiftScript:
    """One top-down grasp-and-lift at ``point`` with fingers closing along world angle ``closing_angle``."""

    NEXT = {"rise": "approach", "approach": "descend", "descend": "close", "lift": "hold"}

    def __init__(
        self,
        state: np.ndarray,
        point: np.ndarray,
        closing_angle: float,
        *,
        travel_height: float | None = None,
        approach_height: float = 0.12,
        lift_height: float = 0.18,
        speed: float = 0.16,
        close_steps: int = 8,
        patience: int = 40,
        tolerance: float = 0.008,
    ) -> None:
        """``travel_height`` (world z): rise to it first and move across at it (clears the caddy's handle)."""
        self.point = np.asarray(point, dtype=np.float64)
        self.rot_start = Rotation.from_rotvec(state[3:6])
        self.rot_goal = Rotation.from_rotvec(topdown_rotvec(closing_angle))
        start = np.asarray(state[:3], dtype=np.float64)
        travel = max(self.point[2] + approach_height, travel_height or -np.inf)
        self.waypoints = {
            "rise": np.array([start[0], start[1], max(start[2], travel)]),
            "approach": np.array([self.point[0], self.point[1], travel]),
            "descend": self.point,
            "lift": self.point + [0, 0, lift_height],
        }
        self.step_len = speed * DT
        self.close_steps, self.patience, self.tolerance = close_steps, patience, tolerance
        self.target = start.copy()
        self.start = self.waypoints["rise"]
        self.phase, self.count, self.gripper = "rise", 0, -1.0

    def _toward(self, goal: np.ndarray) -> bool:
        """Move the commanded target toward ``goal``; True once the target has reached it."""
        d = goal - self.target
        n = float(np.linalg.norm(d))
        self.target = goal.copy() if n <= self.step_len else self.target + d * (self.step_len / n)
        return n <= self.step_len

    def _rotation(self) -> np.ndarray:
        above = self.waypoints["approach"]
        total = max(float(np.linalg.norm(above - self.start)), 1e-6)
        frac = {"rise": 0.0, "approach": 1.0 - np.linalg.norm(above - self.target) / total}.get(self.phase, 1.0)
        rots = Rotation.concatenate([self.rot_start, self.rot_goal])
        return Slerp([0.0, 1.0], rots)([max(frac, 0.0)])[0].as_rotvec()

    def act(self, state: np.ndarray) -> np.ndarray:
        pos = np.asarray(state[:3])
        self.count += 1
        if self.phase in self.waypoints:
            goal = self.waypoints[self.phase]
            reached = self._toward(goal)
            if reached and (np.linalg.norm(pos - goal) < self.tolerance or self.count > self.patience + 60):
                self.phase = self.NEXT[self.phase]
                self.count = 0
        elif self.phase == "close":
            self.gripper = 1.0
            if self.count >= self.close_steps:
                self.phase, self.count = "lift", 0
        return np.concatenate([self.target, self._rotation(), [self.gripper]]).astype(np.float32)


class CaddyExpert:
    """The paper's RNG-directed demonstrator: a uniformly drawn free affordance, jittered along its length."""

    JITTER = {"center_handle": 0.04, "left_end_handle": 0.015, "right_end_handle": 0.015}

    def __init__(self, env, rng: np.random.Generator, affordance: str | None = None) -> None:
        points = env.affordance_points()
        free = [a for a in points if a not in env.blocked]
        if affordance is not None and affordance not in points:
            raise ValueError(f"unknown caddy affordance {affordance!r}; expected one of {sorted(points)}")
        self.affordance = affordance or free[rng.integers(len(free))]
        pos, mat = env._rs.caddy_pose()
        along = mat[:, 1] * rng.uniform(-1, 1) * self.JITTER.get(self.affordance, 0.025)
        closing = float(np.arctan2(mat[1, 0], mat[0, 0]))
        self.env = env
        self.script = GraspLiftScript(
            env.eef_state(), points[self.affordance] + along, closing, travel_height=TRAVEL_HEIGHT
        )

    def act(self) -> np.ndarray:
        return self.script.act(self.env.eef_state())


class ObjectLiftExpert:
    """Varied grasp points: across the object's narrowest horizontal direction, shifted along its length.

    Round objects (cylinder, ball, built-ins) get a random closing direction instead; a tee is taken by its
    stem. Tall objects are taken near the top; flat ones as low as the fingertips can go above the table.
    """

    def __init__(self, env, rng: np.random.Generator) -> None:
        pos, mat, half = env.object_frame()
        round_ = env.object_spec.kind in ("cylinder", "ball", "milk", "bottle")
        if round_:
            closing, along, offset = rng.uniform(-np.pi, np.pi), np.zeros(3), 0.0
        else:
            narrow, long = (0, 1) if half[0] <= half[1] else (1, 0)
            axis = mat[:, narrow]
            closing = float(np.arctan2(axis[1], axis[0]))
            along = mat[:, long]
            room = half[long] - 0.012 if env.object_spec.kind != "dumbbell" else 0.5 * env.object_spec.dims[0]
            offset = rng.uniform(-1, 1) * max(room, 0.0) * 0.6
        top = pos[2] + half[2]
        z = max(top - min(0.025, half[2]), env._rs.table_top + 0.012)
        if env.object_spec.kind == "tee":  # the stem near its free end: the bar would be under a finger elsewhere
            along, offset = mat[:, 1], half[1] - 0.009
            closing = float(np.arctan2(mat[1, 0], mat[0, 0]))
        point = np.array([pos[0], pos[1], z]) + along * offset
        self.env = env
        self.script = GraspLiftScript(env.eef_state(), point, closing, lift_height=0.15)

    def act(self) -> np.ndarray:
        return self.script.act(self.env.eef_state())
