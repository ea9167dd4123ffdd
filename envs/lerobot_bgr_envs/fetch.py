"""gymnasium-robotics' FetchPickAndPlace (used unmodified) as a BGR task: EE-delta actions, long horizon.

The peer env (``MujocoFetchPickAndPlaceEnv``) is subclassed only to add the test's hidden wall to its scene;
everything else is this wrapper's, each point tested in ``tests/test_fetch.py``:

* goal-dict observations become LeRobot's ``agent_pos`` (gripper position first — the point the deltas move —,
  finger joints, gripper and finger velocities) and ``environment_state`` (block position and rotation, goal);
* actions are metres (``[dx, dy, dz, grip]``, ``grip`` +1 opens): the peer scales ``[-1, 1]`` by 5 cm per
  step, so deltas are divided by :data:`MAX_DELTA`, and clipped beyond it (``info["action_clipped"]``). The
  peer moves its target a delta from where the gripper *is* each step, and the gripper covers about two
  thirds of it within the step (no hidden accumulation, unlike SO-101);
* the peer's 50-step limit leaves no room for retries: the registered id allows 200 steps (8 s at 25 Hz);
* the goal is on the table and at least :data:`MIN_CARRY` from the block (redrawn from the env's stream), so
  every episode is a carry;
* ``info["is_success"]`` is the peer's, and there is a ``task_description``.

The hidden test-time perturbation (``task="test"``) is the one of ``bgr_so101``: an invisible, unobserved wall
across the straight path from block to goal that stops a block carried low (the arm passes through it), while
a carry over a high arc clears it. :class:`FetchExpert` carries either way, drawn per demo.
"""

from __future__ import annotations

import contextlib
import io
import sys

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from lerobot_bgr_envs import hidden_wall

TASKS = ("train", "test")
ENV_STATE_DIM = 9  # block position, block rotation, goal
MAX_DELTA = 0.05  # metres per step: the peer's scale of a full command
MIN_CARRY = 0.15
WALL_HALF_SIZE = (0.005, 0.06, 0.06)  # 1 cm thick, 12 cm wide, 12 cm tall from the table
CARRY_RISE = 0.05  # the straight carry's block height above the table
ARC_RISE = 0.20  # the arc's
_WALL_BIT = 2  # the peer's scene uses collision bit 1 only (checked)


def peer_env_class():
    """The peer's ``MujocoFetchPickAndPlaceEnv``.

    gymnasium-robotics 1.2.1-1.4.2 prints a notice on import (through ``farama_notifications``) that its
    *Adroit* envs' rewards changed; it concerns no Fetch env, and every collect worker would print it again.
    The first import here drops that line from stderr and passes anything else through."""
    if "gymnasium_robotics" not in sys.modules:
        buf = io.StringIO()
        with contextlib.redirect_stderr(buf):
            import gymnasium_robotics  # noqa: F401
        rest = [line for line in buf.getvalue().splitlines() if "AdroitHand" not in line]
        if rest:
            print("\n".join(rest), file=sys.stderr)
    from gymnasium_robotics.envs.fetch.pick_and_place import MujocoFetchPickAndPlaceEnv

    return MujocoFetchPickAndPlaceEnv


def _walled_fetch_class():
    MujocoFetchPickAndPlaceEnv = peer_env_class()  # noqa: N806 (a class)

    class WalledFetchPickAndPlace(MujocoFetchPickAndPlaceEnv):
        """The peer's env with the hidden wall in its scene (``lerobot_bgr_envs.hidden_wall``)."""

        def _initialize_simulation(self):
            super()._initialize_simulation()
            old, state = self.model, self.data
            new, self.wall_body, self.wall_geom = hidden_wall.compile_with_wall(
                mujoco.MjSpec.from_file(self.fullpath), old, WALL_HALF_SIZE, "object0", _WALL_BIT
            )
            new.eq_data[:] = old.eq_data  # the peer's _env_setup re-anchored the mocap weld in its model
            data = mujoco.MjData(new)
            for name in ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat"):
                getattr(data, name)[:] = getattr(state, name)
            data.time = state.time
            mujoco.mj_forward(new, data)
            self.model, self.data = new, data
            self._model_names = self._utils.MujocoModelNames(new)

    return WalledFetchPickAndPlace


# bgr overrides for this task (BGRConfig fields): EE deltas in metres, the moved point first in the state (all
# derived); the monitor looks back 8 steps, a fifth of an expert demo.
BGR_GEOMETRY = {"action_space": {"type": "delta_ee"}, "k": 8}


def _peer(task: str):
    if task == "test":
        return _walled_fetch_class()()
    return peer_env_class()()


class FetchPickPlaceEnv(gym.Env):
    """``task``: ``train`` (the peer's scene) or ``test`` (with the hidden wall). State observations only."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}
    TASKS = TASKS

    def __init__(self, task: str = "train", obs_type: str = "state", image_size: int = 84) -> None:
        if task not in TASKS:
            raise ValueError(f"unknown bgr_fetch task {task!r}; expected one of {TASKS}")
        if obs_type != "state":
            raise ValueError(f"bgr_fetch supports obs_type 'state' only, got {obs_type!r}")
        self.task, self.obs_type = task, obs_type
        self.task_description = "pick up the block and place it on the goal"
        self.render_mode = "rgb_array"
        self.sim = _peer(task)
        self.sim.target_in_the_air = False  # on the table: a carry, which the wall can cut
        low = np.array([-MAX_DELTA] * 3 + [-1.0], np.float32)
        self.action_space = spaces.Box(low, -low, dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "agent_pos": spaces.Box(-np.inf, np.inf, (10,), np.float32),
                "environment_state": spaces.Box(-np.inf, np.inf, (ENV_STATE_DIM,), np.float32),
            }
        )
        self._raw: dict | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        raw, _ = self.sim.reset(seed=seed)
        for _ in range(1000):  # redraw from the same stream until block and goal are MIN_CARRY apart
            if np.linalg.norm(raw["desired_goal"][:2] - raw["observation"][3:5]) >= MIN_CARRY:
                break
            raw, _ = self.sim.reset()
        self._raw = raw
        if self.task == "test":
            hidden_wall.place(
                self.sim.model,
                self.sim.data,
                self.sim.wall_body,
                raw["observation"][3:5],
                raw["desired_goal"][:2],
                self.table_height,
                WALL_HALF_SIZE,
            )
        return self._obs(raw), self._info(False)

    def step(self, action):
        action = np.asarray(action, np.float32)
        if action.shape != (4,):
            raise ValueError(f"bgr_fetch actions are [dx, dy, dz, grip], got shape {action.shape}")
        clipped = np.clip(action, self.action_space.low, self.action_space.high)
        peer = np.concatenate([clipped[:3] / MAX_DELTA, clipped[3:]])
        raw, reward, terminated, truncated, info = self.sim.step(peer)
        self._raw = raw
        out = self._info(bool(info["is_success"]))
        out["action_clipped"] = bool(np.any(clipped != action))
        return self._obs(raw), reward, terminated, truncated, out

    def render(self) -> np.ndarray:
        self.sim.render_mode = "rgb_array"
        return self.sim.render()

    def close(self) -> None:
        self.sim.close()

    @property
    def table_height(self) -> float:
        """The block's resting height (the peer's ``height_offset``), minus half the block."""
        return float(self.sim.height_offset) - 0.025

    @property
    def grip_pos(self) -> np.ndarray:
        return np.asarray(self._raw["observation"][:3], np.float64)

    @property
    def block_pos(self) -> np.ndarray:
        return np.asarray(self._raw["observation"][3:6], np.float64)

    @property
    def goal_pos(self) -> np.ndarray:
        return np.asarray(self._raw["desired_goal"], np.float64)

    def touching_wall(self) -> bool:
        return self.task == "test" and hidden_wall.touching(self.sim.data, self.sim.wall_geom)

    @staticmethod
    def _obs(raw: dict) -> dict:
        o = raw["observation"]
        # gripper position, finger joints, gripper velocity, finger velocities | block position, rotation, goal
        agent = np.concatenate([o[0:3], o[9:11], o[20:23], o[23:25]]).astype(np.float32)
        env = np.concatenate([o[3:6], o[11:14], raw["desired_goal"]]).astype(np.float32)
        return {"agent_pos": agent, "environment_state": env}

    def _info(self, success: bool) -> dict:
        return {"is_success": success, "failure": self.touching_wall()}


class FetchExpert:
    """A privileged scripted expert of ours: above the block, down, close, carry (straight and low, or over a
    high arc, drawn per demo), down onto the goal, with every step at most :data:`MAX_DELTA`."""

    ROUTES = ("straight", "arc")

    def __init__(self, env: FetchPickPlaceEnv, rng: np.random.Generator | None, route: str | None = None) -> None:
        rng = rng or np.random.default_rng(0)
        self.env, self.route = env, route or str(rng.choice(self.ROUTES))
        if self.route not in self.ROUTES:
            raise ValueError(f"route must be one of {self.ROUTES}, got {route!r}")
        block, goal, table = env.block_pos, env.goal_pos, env.table_height
        rise = CARRY_RISE if self.route == "straight" else ARC_RISE
        top = table + 0.025 + rise
        self.plan = [  # (target of the gripper, gripper command, tolerance, then hold this many steps)
            (block + [0, 0, 0.08], 1.0, 0.01, 0),
            (block + [0, 0, 0.0], 1.0, 0.006, 0),
            (block, -1.0, 1.0, 6),  # close
            (np.array([*block[:2], top]), -1.0, 0.01, 0),
            (np.array([*goal[:2], top]), -1.0, 0.01, 0),
            (goal, -1.0, 0.008, 100),
        ]
        self.stage, self.held = 0, 0

    def act(self) -> np.ndarray:
        target, grip, tol, hold = self.plan[self.stage]
        error = target - self.env.grip_pos
        if np.linalg.norm(error) < tol and self.stage < len(self.plan) - 1:
            if self.held >= hold:
                self.stage, self.held = self.stage + 1, 0
                target, grip, tol, hold = self.plan[self.stage]
                error = target - self.env.grip_pos
            else:
                self.held += 1
        return np.array([*np.clip(error, -MAX_DELTA, MAX_DELTA), grip], np.float32)


def make_env(task: str = "train", obs_type: str = "state", image_size: int = 84) -> FetchPickPlaceEnv:
    """The collection entry point (``lerobot-bgr collect --env bgr_fetch``)."""
    return FetchPickPlaceEnv(task=task, obs_type=obs_type, image_size=image_size)
