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

import mujoco
import numpy as np

from lerobot_bgr_envs import hidden_wall
from lerobot_bgr_envs.walled_peer import TASKS, WalledPeerEnv  # noqa: F401 (TASKS: configs.py reads module.TASKS)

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


class FetchPickPlaceEnv(WalledPeerEnv):
    """``task``: ``train`` (the peer's scene) or ``test`` (with the hidden wall). State observations only."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}
    NAME = "bgr_fetch"
    TASK_DESCRIPTION = "pick up the block and place it on the goal"
    MAX_DELTA = MAX_DELTA
    AGENT_DIM = 10
    ENV_STATE_DIM = ENV_STATE_DIM
    MIN_CARRY = MIN_CARRY
    WALL_HALF_SIZE = WALL_HALF_SIZE

    def _make_sim(self, task: str):
        self._raw: dict | None = None
        sim = _peer(task)
        sim.target_in_the_air = False  # on the table: a carry, which the wall can cut
        return sim

    def _peer_reset(self, seed: int | None) -> dict:
        self._raw = super()._peer_reset(seed)
        return self._raw

    def _peer_step(self, action: np.ndarray):
        peer = np.concatenate([action[:3] / MAX_DELTA, action[3:]])  # the peer scales [-1, 1] by MAX_DELTA
        raw, reward, terminated, truncated, info = self.sim.step(peer)
        self._raw = raw
        return raw, reward, terminated, truncated, bool(info["is_success"])

    def render(self) -> np.ndarray:
        self.sim.render_mode = "rgb_array"
        return self.sim.render()

    @property
    def wall_ids(self) -> tuple[int, int]:
        return self.sim.wall_body, self.sim.wall_geom

    @property
    def wall_bottom(self) -> float:
        return self.table_height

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

    def _obs(self, raw: dict) -> dict:
        o = raw["observation"]
        # gripper position, finger joints, gripper velocity, finger velocities | block position, rotation, goal
        agent = np.concatenate([o[0:3], o[9:11], o[20:23], o[23:25]]).astype(np.float32)
        env = np.concatenate([o[3:6], o[11:14], raw["desired_goal"]]).astype(np.float32)
        return {"agent_pos": agent, "environment_state": env}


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
