"""PointGoals: a HiP-MDP in miniature for CPU tests and smoke runs (no simulator).

A point robot starts near home and must reach one of four goals. In the ``test`` variant an invisible wall
(the hidden parameter z, seeded per episode) blocks ``num_blocked`` goals: the robot stops at the wall, and
nothing in the observation shows it — the CaddyGrasp idea in 2-D. Actions are absolute position targets
that the robot tracks at most ``max_speed`` per step, like an end-effector controller.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

TASKS = ("train", "test")

# How a bgr policy should read this robot (BGRConfig fields): planar absolute position actions, the position
# first in the state, no gripper or orientation; recovery goes straight back to home (0, 0).
# bgr overrides for this robot (BGRConfig fields): the monitor looks back 8 steps (an expert needs ~40). The
# action space (2-D absolute targets: no rotation, gripper or lift axis) is what bgr derives from the action
# size, and home is the demos' mean start (the origin), recorded by the value head.
BGR_GEOMETRY = {"k": 8}


class PointGoalsEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str = "train",
        obs_type: str = "state",
        num_goals: int = 4,
        num_blocked: int = 2,
        max_speed: float = 0.03,
        wall_radius: float = 0.55,
        image_size: int = 32,
        render_mode: str | None = "rgb_array",
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"unknown task variant {task!r}; expected one of {TASKS}")
        if obs_type not in ("state", "pixels_state"):
            raise ValueError(f"obs_type must be 'state' or 'pixels_state', got {obs_type!r}")
        if not 0 <= num_blocked < num_goals:
            raise ValueError(f"num_blocked must be in [0, {num_goals}), got {num_blocked}")
        if image_size < 16:
            raise ValueError(f"image_size must be >= 16, got {image_size}")
        self.task, self.obs_type, self.render_mode = task, obs_type, render_mode
        self.task_description = "reach a goal the wall does not block"
        self.num_goals, self.num_blocked = num_goals, num_blocked if task == "test" else 0
        self.max_speed, self.wall_radius, self.image_size = max_speed, wall_radius, image_size
        ang = np.arange(num_goals) * 2 * math.pi / num_goals + math.pi / 4
        self.goals = np.stack([np.cos(ang), np.sin(ang)], -1).astype(np.float32) * 0.8
        spaces = {
            "agent_pos": gym.spaces.Box(-1.5, 1.5, (2,), np.float32),
            "environment_state": gym.spaces.Box(-1.5, 1.5, (2 * num_goals,), np.float32),
        }
        if obs_type == "pixels_state":
            spaces["pixels"] = gym.spaces.Dict({"top": gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)})
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(-1.5, 1.5, (2,), np.float32)
        self.pos = np.zeros(2, np.float32)
        self.blocked = np.zeros(num_goals, bool)

    # ------------------------------------------------------------------------------------------ dynamics
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # start state and z come from separate streams, so train/test at one seed start identically
        self.pos = self.np_random.uniform(-0.05, 0.05, 2).astype(np.float32)
        self._at_wall = False
        # a seedless reset continues the env's own stream (reproducible autoresets), never fresh entropy
        z_rng = self.np_random if seed is None else np.random.default_rng(seed + 7919)
        self.blocked = np.zeros(self.num_goals, bool)
        if self.num_blocked:
            self.blocked[z_rng.permutation(self.num_goals)[: self.num_blocked]] = True
        if options and "blocked" in options:
            blocked = np.asarray(options["blocked"], bool)
            if blocked.shape != (self.num_goals,) or blocked.all():
                raise ValueError(f"options['blocked'] must be {self.num_goals} bools, not all True")
            self.blocked = blocked
        return self._obs(), self._info()

    def _wall_clip(self, new: np.ndarray) -> np.ndarray:
        r = float(np.linalg.norm(new))
        if r <= self.wall_radius + 1e-6:  # (float32 positions on the wall are not pushing through it)
            return new
        cos = self.goals @ new / (np.linalg.norm(self.goals, axis=-1) * r)
        i = int(cos.argmax())
        if self.blocked[i] and cos[i] > math.cos(math.pi / self.num_goals):
            self._at_wall = True
            return (new / r * self.wall_radius).astype(np.float32)
        return new

    def step(self, action):
        action = np.asarray(action, np.float32)
        if action.shape != (2,) or not np.isfinite(action).all():
            raise ValueError(f"action must be 2 finite numbers, got {action!r}")
        delta = action - self.pos
        dist = float(np.linalg.norm(delta))
        if dist > self.max_speed:
            delta *= self.max_speed / dist
        self._at_wall = False
        self.pos = self._wall_clip((self.pos + delta).astype(np.float32))
        info = self._info()
        return self._obs(), float(info["is_success"]), bool(info["is_success"]), False, info

    def goal_distances(self) -> np.ndarray:
        return np.linalg.norm(self.goals - self.pos, axis=-1)

    def _info(self) -> dict:
        d = self.goal_distances()
        i = int(d.argmin())
        # "failure": the robot is pressing against the invisible wall (for detection-delay metrics only)
        return {
            "is_success": bool(d[i] < 0.05 and not self.blocked[i]),
            "blocked": self.blocked.copy(),
            "failure": bool(getattr(self, "_at_wall", False)),
        }

    def _obs(self) -> dict:
        obs = {"agent_pos": self.pos.copy(), "environment_state": self.goals.flatten().copy()}
        if self.obs_type == "pixels_state":
            obs["pixels"] = {"top": self.render()}
        return obs

    def render(self) -> np.ndarray:
        """Top-down view: goals in yellow, the robot in white; the wall is invisible, as in CaddyGrasp."""
        n = self.image_size
        img = np.full((n, n, 3), 30, np.uint8)

        def px(p):
            return np.clip(((np.asarray(p) + 1) / 2 * (n - 1)).round().astype(int), 0, n - 1)

        for g in self.goals:
            x, y = px(g)
            img[max(0, n - 1 - y - 1) : n - y + 1, max(0, x - 1) : x + 2] = (220, 200, 40)
        x, y = px(self.pos)
        img[max(0, n - 1 - y - 1) : n - y + 1, max(0, x - 1) : x + 2] = 255
        return img


class PointGoalsExpert:
    """Scripted expert: a uniformly drawn free goal (diverse strategies) as the absolute target.

    The env's rate limit turns the target into a straight, top-speed approach. Commanding the goal itself
    (rather than the next waypoint) keeps the demos' actions inside the region the policy must reach, so a
    min-max normalised, clipped diffusion policy is not stuck just short of the success radius.
    """

    def __init__(self, env: PointGoalsEnv, rng: np.random.Generator) -> None:
        free = np.flatnonzero(~env.blocked)
        self.env, self.goal = env, env.goals[rng.choice(free)].copy()

    def act(self) -> np.ndarray:
        return self.goal.copy()


def make_env(task: str = "train", obs_type: str = "state", image_size: int = 32) -> PointGoalsEnv:
    """The collection entry point (``lerobot-bgr collect --env bgr_point``)."""
    return PointGoalsEnv(task=task, obs_type=obs_type, image_size=image_size)
