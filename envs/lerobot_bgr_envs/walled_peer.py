"""The structure the peer-env wrappers share (``bgr_so101``, ``bgr_fetch``): a peer's pick-and-place scene
held, not forked, with EE-delta actions in metres, block and goal drawn at least a carry apart, and on ``test``
the hidden wall of :mod:`lerobot_bgr_envs.hidden_wall` across the straight carry.

A subclass says how to build and drive its peer (:meth:`_make_sim`, :meth:`_peer_step`), where the block, the
goal and the wall are, and how its observations map to LeRobot's ``agent_pos`` / ``environment_state``; this
class owns the checks, the spaces, the seeded reset, the clipping, and the ``info`` keys LeRobot and BGR read.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_bgr_envs import hidden_wall

TASKS = ("train", "test")


class WalledPeerEnv(gym.Env):
    """``task``: ``train`` (the peer's scene) or ``test`` (with the hidden wall). State observations only."""

    metadata = {"render_modes": ["rgb_array"]}
    TASKS = TASKS
    NAME = ""  # the env type, for messages
    TASK_DESCRIPTION = ""
    ACTION_NAMES = "[dx, dy, dz, grip]"
    MAX_DELTA = 0.0  # metres per step
    GRIP_RANGE = (-1.0, 1.0)  # the gripper command's bounds
    AGENT_DIM = 0
    ENV_STATE_DIM = 0
    MIN_CARRY = 0.0  # block and goal are at least this far apart (m)
    WALL_HALF_SIZE: tuple[float, float, float] = (0.0, 0.0, 0.0)
    WALL_AT = 0.5  # the wall's place on the line from block to goal

    def __init__(self, task: str = "train", obs_type: str = "state", image_size: int = 84) -> None:
        if task not in TASKS:
            raise ValueError(f"unknown {self.NAME} task {task!r}; expected one of {TASKS}")
        if obs_type != "state":
            raise ValueError(f"{self.NAME} supports obs_type 'state' only, got {obs_type!r}")
        self.task, self.obs_type = task, obs_type
        self.task_description = self.TASK_DESCRIPTION
        self.render_mode = "rgb_array"
        self.sim = self._make_sim(task)
        low = np.array([-self.MAX_DELTA] * 3 + [self.GRIP_RANGE[0]], np.float32)
        high = np.array([self.MAX_DELTA] * 3 + [self.GRIP_RANGE[1]], np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "agent_pos": spaces.Box(-np.inf, np.inf, (self.AGENT_DIM,), np.float32),
                "environment_state": spaces.Box(-np.inf, np.inf, (self.ENV_STATE_DIM,), np.float32),
            }
        )

    # ---------------------------------------------------------------------------- what a peer provides
    def _make_sim(self, task: str):
        """The peer env (with the hidden wall in its scene on ``test``)."""
        raise NotImplementedError

    def _peer_reset(self, seed: int | None) -> dict:
        """Reset the peer (``seed`` None: continue its own stream); its raw observation."""
        raw, _ = self.sim.reset(seed=seed)
        return raw

    def _peer_step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, bool]:
        """Step the peer with a clipped action in metres: (raw observation, reward, terminated, truncated,
        success)."""
        raise NotImplementedError

    def _obs(self, raw: dict) -> dict:
        raise NotImplementedError

    @property
    def block_pos(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def goal_pos(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def wall_ids(self) -> tuple[int, int]:
        """The wall's (body, geom) ids in the peer's model (``test`` only)."""
        raise NotImplementedError

    @property
    def wall_bottom(self) -> float:
        """The height the wall stands on (the table under the block)."""
        raise NotImplementedError

    # ------------------------------------------------------------------------------------------ gym
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # seedless resets (vector autoresets) continue the peer's own stream; it was seeded by the first reset
        raw = self._peer_reset(seed)
        for _ in range(1000):  # redraw (from the same stream) until block and goal are MIN_CARRY apart
            if np.linalg.norm(self.goal_pos[:2] - self.block_pos[:2]) >= self.MIN_CARRY:
                break
            raw = self._peer_reset(None)
        if self.task == "test":
            body, _ = self.wall_ids
            hidden_wall.place(
                self.sim.model, self.sim.data, body, self.block_pos[:2], self.goal_pos[:2], self.wall_bottom,
                self.WALL_HALF_SIZE, self.WALL_AT,
            )  # fmt: skip
        return self._obs(raw), self._info(False)

    def step(self, action):
        action = np.asarray(action, np.float32)
        if action.shape != (4,):
            raise ValueError(f"{self.NAME} actions are {self.ACTION_NAMES}, got shape {action.shape}")
        clipped = np.clip(action, self.action_space.low, self.action_space.high)
        raw, reward, terminated, truncated, success = self._peer_step(clipped)
        out = self._info(success)
        out["action_clipped"] = bool(np.any(clipped != action))
        return self._obs(raw), reward, terminated, truncated, out

    def render(self) -> np.ndarray:
        return self.sim.render()

    def close(self) -> None:
        self.sim.close()

    def touching_wall(self) -> bool:
        return self.task == "test" and hidden_wall.touching(self.sim.data, self.wall_ids[1])

    def _info(self, success: bool) -> dict:
        # "failure": the attempt is against the hidden wall (evaluate() measures detection delay from it)
        return {"is_success": success, "failure": self.touching_wall()}
