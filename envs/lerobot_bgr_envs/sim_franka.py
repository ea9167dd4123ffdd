"""A simulated Franka (our robosuite scenes) behind LeRobot's ``Robot`` API, so LeRobot's robot CLIs reach our tasks.

Features, in LeRobot's convention: proprio as ``<name>.pos`` scalars (``ee_x ... ee_rz, gripper_width`` for
``control=ee``; ``joint_0 ... joint_6, gripper_width`` for ``control=joint``), cameras ``agentview`` and
``eye_in_hand`` as ``(H, W, 3)`` uint8; actions ``x.pos ... rz.pos, gripper.pos`` (absolute end-effector targets, the
env's convention) or ``joint_0.pos ... joint_6.pos, gripper.pos``. The privileged object pose is never exposed: a
policy deployed through ``lerobot-rollout`` sees what a real robot's sensors would give it.

**When does the scene reset?** LeRobot's recorders never tell a robot that an episode starts or ends (episodes end
on wall-clock ``episode_time_s``; between them only teleop actions, or nothing, reach the robot). A real operator
resets the scene by hand; here the robot does it, on either of two signals:

1. *LeRobot's return-to-initial-position command* (``lerobot-rollout``'s episodic strategy between episodes and at
   teardown): an action carrying the robot's observation-only ``.pos`` keys. The first one resets the scene (a fresh
   start state, the arm at its start pose); the rest of the interpolation is then a no-op.
2. *The recorder's clock* (``episode_time_s`` / ``reset_time_s`` set equal to the dataset's): the robot times each
   episode from its first observation, as the recorder does from just before it; the first call once
   ``episode_time_s`` has passed belongs to the reset phase, so the scene resets there, and the arm stays parked
   (actions are held, not executed) until ``reset_time_s`` has passed since. Because the robot's clock starts after
   the recorder's, it can only act late, never inside an episode: at worst a reset comes one control step late
   (that unrecorded reset-phase step still moves the old scene) or an un-park does (the episode's first frame is a
   still one).

Success is latched per scene; frames after it are the robot holding still. Neither it nor the scene index fits a
LeRobot dataset column (rollout keeps only ``.pos`` / ``.vel`` scalars), so ``events_path`` logs them per step.
"""

from __future__ import annotations

import json
import time
from functools import cached_property

import numpy as np
from lerobot.robots.robot import Robot

from lerobot_bgr_envs.config_sim_franka import BGRSimFrankaConfig
from lerobot_bgr_envs.entry_points import load_object
from lerobot_bgr_envs.tasks import TASKS

EE_STATE = ("ee_x", "ee_y", "ee_z", "ee_rx", "ee_ry", "ee_rz", "gripper_width")
JOINT_STATE = tuple(f"joint_{i}" for i in range(7)) + ("gripper_width",)
EE_ACTIONS = ("x", "y", "z", "rx", "ry", "rz", "gripper")  # FrankaGymEnv.action_names, known before connect
JOINT_ACTIONS = tuple(f"joint_{i}" for i in range(7)) + ("gripper",)
CAMERA_NAMES = ("agentview", "eye_in_hand")

_CONNECTED: dict[str | None, BGRSimFranka] = {}


def connected_sim_franka(robot_id: str | None = None) -> BGRSimFranka:
    """The connected ``bgr_sim_franka`` with this ``--robot.id`` (the privileged teleoperator reads its scene)."""
    if robot_id not in _CONNECTED:
        have = sorted(str(k) for k in _CONNECTED) or "none"
        raise RuntimeError(f"no connected bgr_sim_franka with id {robot_id!r} in this process (connected: {have})")
    return _CONNECTED[robot_id]


class BGRSimFranka(Robot):
    config_class = BGRSimFrankaConfig
    name = "bgr_sim_franka"

    def __init__(self, config: BGRSimFrankaConfig):
        config.validate()  # here, so that a bad --robot.* flag reaches the CLI with its own message
        super().__init__(config)
        self.config = config
        self.env = None
        self.scene = -1  # resets since connect; scene i starts from seed + i
        self.step_in_scene = 0
        self.solved_at: int | None = None  # the step at which this scene's success first held
        self.parked = False
        size = config.image_size
        self.cameras = {cam: (size, size, 3) for cam in CAMERA_NAMES} if size else {}
        self._obs: dict = {}
        self._episode_t0: float | None = None  # the robot's clock for the current episode / reset phase
        self._reset_t0: float | None = None
        self._log = None

    # ------------------------------------------------------------------------------------------ features
    @property
    def state_names(self) -> tuple[str, ...]:
        return JOINT_STATE if self.config.control == "joint" else EE_STATE

    @property
    def action_names(self) -> tuple[str, ...]:
        return JOINT_ACTIONS if self.config.control == "joint" else EE_ACTIONS

    @cached_property
    def observation_features(self) -> dict:
        return {f"{n}.pos": float for n in self.state_names} | dict(self.cameras)

    @cached_property
    def action_features(self) -> dict:
        return {f"{n}.pos": float for n in self.action_names}

    @cached_property
    def _observation_only_keys(self) -> frozenset[str]:
        return frozenset(k for k, v in self.observation_features.items() if v is float) - set(self.action_features)

    # ---------------------------------------------------------------------------------------- lifecycle
    @property
    def is_connected(self) -> bool:
        return self.env is not None

    @property
    def is_calibrated(self) -> bool:
        return True  # a simulation has nothing to calibrate

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def connect(self, calibrate: bool = True) -> None:
        if self.is_connected:
            raise RuntimeError(f"{self} is already connected")
        if self.config.id in _CONNECTED:
            raise RuntimeError(f"another bgr_sim_franka with id {self.config.id!r} is connected in this process")
        self.env = self._make_env()
        if self.config.events_path is not None:
            self.config.events_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.config.events_path, "a")
        _CONNECTED[self.config.id] = self
        self.reset_scene()

    def disconnect(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
        if self._log is not None:
            self._log.close()
            self._log = None
        _CONNECTED.pop(self.config.id, None)

    def _make_env(self):
        cfg = self.config
        kw = dict(
            task=cfg.variant,
            obs_type="pixels" if cfg.image_size else "state",
            image_size=cfg.image_size or 84,
            control=cfg.control,
            hold_steps=cfg.hold_steps,
        )
        return load_object(TASKS[cfg.task].env_class)(**kw)

    # -------------------------------------------------------------------------------------------- scene
    def reset_scene(self) -> None:
        """A fresh start state (seed + scene index), the arm at its start pose; the success latch cleared."""
        self.scene += 1
        seed = self.config.seed + self.scene
        self._obs, _ = self.env.reset(seed=seed)
        self.step_in_scene, self.solved_at = 0, None
        self._event({"scene": self.scene, "reset": True, "seed": seed})

    @property
    def success(self) -> bool:
        return self.solved_at is not None

    def _clock(self) -> None:
        """The recorder-clock protocol (module docstring, signal 2); a no-op without ``episode_time_s``."""
        if self.config.episode_time_s is None:
            return
        now = time.perf_counter()
        if self.parked:
            if now - self._reset_t0 >= self.config.reset_time_s:
                self.parked, self._episode_t0 = False, now  # this call is the next episode's first
        elif self._episode_t0 is None:
            self._episode_t0 = now
        elif now - self._episode_t0 >= self.config.episode_time_s:
            self.reset_scene()
            self.parked, self._reset_t0 = True, now

    # ----------------------------------------------------------------------------------------- robot IO
    def get_observation(self) -> dict:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        self._clock()
        state = self._obs["agent_pos"]
        obs = {f"{n}.pos": float(v) for n, v in zip(self.state_names, state, strict=True)}
        for cam in self.cameras:
            obs[cam] = self._obs["pixels"][cam]
        return obs

    def send_action(self, action: dict) -> dict:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        if self._observation_only_keys & set(action):  # LeRobot's return-to-initial-position (signal 1)
            if not self.parked and self.step_in_scene > 0:
                self.reset_scene()
            return action
        missing = [k for k in self.action_features if k not in action]
        if missing:
            raise ValueError(f"bgr_sim_franka action is missing {missing}; it takes {list(self.action_features)}")
        if self.parked:  # reset phase: the scene is being set up, the arm holds
            return action
        vec = np.array([float(action[k]) for k in self.action_features], dtype=np.float32)
        self._obs, _, _, _, info = self.env.step(vec)
        self.step_in_scene += 1
        if info["is_success"] and self.solved_at is None:
            self.solved_at = self.step_in_scene
        self._event({"scene": self.scene, "step": self.step_in_scene, "success": bool(info["is_success"]),
                     "solved": self.success})  # fmt: skip
        return action

    def _event(self, record: dict) -> None:
        if self._log is not None:
            self._log.write(json.dumps(record) + "\n")
            self._log.flush()
