"""The gymnasium side shared by the Franka tasks: action/observation spaces, seeding, success, rendering.

Action (20 Hz, absolute, world frame): ``[x, y, z, r(3), gripper]``. ``r`` is an axis-angle rotation of the
gripper *relative to the top-down reference* :data:`R_REF` (fingers closing along world y), so top-down grasps
at any yaw are small, continuous vectors ``(0, 0, psi)`` — the raw world axis-angle of a top-down gripper sits
at the pi-discontinuity, which a diffusion policy cannot learn across. Gripper: -1 open, +1 closed. Targets
outside the workspace box are clipped to it (a safety limit, as on a real arm) and reported in
``info["action_clipped"]``.

Observation: ``agent_pos`` = ``[eef pos(3), eef r(3) in the same convention, gripper width]``;
``environment_state`` = privileged object state (never any barrier); ``pixels`` = ``{agentview, eye_in_hand}``
uint8 HWC, upright. ``obs_type``: ``state`` (agent_pos + environment_state), ``pixels`` (agent_pos + pixels),
``pixels_state`` (all three).
"""

from __future__ import annotations

import logging

import gymnasium as gym
import numpy as np
from scipy.spatial.transform import Rotation

from lerobot_bgr_envs.robosuite_task import CAMERAS, TABLE_OFFSET, FrankaTableTask, StartState

logging.getLogger("robosuite_logs").setLevel(logging.ERROR)  # robosuite's per-build controller chatter

OBS_TYPES = ("state", "pixels", "pixels_state")
IMAGE_SIZES = range(32, 257)
R_REF = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # columns: tool x, y, z in world
# Documented recovery geometry (RetractRecovery / BGRConfig defaults for these envs).
# The controller frame at the robot's initial joint configuration (measured: -0.103, 0, 1.011): every demo starts
# there, so a retract to it puts the policy back in distribution. (A home 9 cm higher, above the travel height,
# left the value head reading ~0.3 there and the base policy hesitating: BGR re-triggered at home over and over.)
HOME_POSITION = (-0.10, 0.0, 1.01)
# ... and the gripper's orientation there, in the action's ``r`` convention (measured: mean over 40 start states
# -0.125, 0.001, 0.004; std 0.035 about x from the joint noise). The exact top-down r = 0, which the demos only
# pass through once they have turned to a grasp, read as "above the grasp, about to descend": after every
# retract to it the base policy went straight down where it stood and the value head read ~0.5 there.
HOME_ROTATION = (-0.125, 0.0, 0.0)
RETRACT_HEIGHT = 0.10
WORKSPACE_LOW = np.array([-0.35, -0.40, TABLE_OFFSET[2] + 0.0])
WORKSPACE_HIGH = np.array([0.35, 0.40, TABLE_OFFSET[2] + 0.55])
ACTION_LOW = np.concatenate([WORKSPACE_LOW, [-np.pi] * 3, [-1.0]]).astype(np.float32)
ACTION_HIGH = np.concatenate([WORKSPACE_HIGH, [np.pi] * 3, [1.0]]).astype(np.float32)

# bgr overrides for these tasks (BGRConfig fields, parts as dicts). The action space ([xyz, r, gripper], absolute)
# is what bgr derives for 7-D absolute actions. The benchmark's recorded results use the open-loop retract with
# the orientation taken from the last command, so these tasks keep it until closed loop is measured on them.
BGR_GEOMETRY = {
    "action_space": {"type": "absolute_ee", "state_rotation_dims": ()},
    "recovery": {
        "mode": "open_loop",
        "lift_height": RETRACT_HEIGHT,
        "home_position": HOME_POSITION,
        "home_rotation": HOME_ROTATION,
    },
}


def tool_to_world_rotvec(r: np.ndarray) -> np.ndarray:
    return (Rotation.from_matrix(R_REF) * Rotation.from_rotvec(r)).as_rotvec()


def world_matrix_to_tool_rotvec(mat: np.ndarray) -> np.ndarray:
    return (Rotation.from_matrix(R_REF).inv() * Rotation.from_matrix(mat)).as_rotvec()


def topdown_rotvec(closing_angle: float) -> np.ndarray:
    """``r`` of a top-down gripper whose fingers close along world angle ``closing_angle`` (mod pi)."""
    psi = np.pi / 2 - closing_angle  # tool z points down, so a tool yaw psi turns the closing axis by -psi
    psi = (psi + np.pi / 2) % np.pi - np.pi / 2
    return np.array([0.0, 0.0, psi])


class FrankaGymEnv(gym.Env):
    """Base of CaddyGrasp / SimObjectLift; subclasses build the robosuite task and say what success is."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    TASKS: tuple[str, ...] = ()
    ENV_STATE_DIM: int = 0
    task_description = ""

    def __init__(
        self,
        task: str = "train",
        obs_type: str = "state",
        image_size: int = 84,
        render_mode: str | None = "rgb_array",
        cheap_render: bool = True,
        hold_steps: int = 3,
    ) -> None:
        if task not in self.TASKS:
            raise ValueError(f"unknown task variant {task!r} for {type(self).__name__}; expected one of {self.TASKS}")
        if obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}")
        if image_size not in IMAGE_SIZES:
            raise ValueError(
                f"image_size {image_size} is not supported: use {IMAGE_SIZES.start}..{IMAGE_SIZES.stop - 1}"
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        if hold_steps < 1:
            raise ValueError(f"hold_steps must be >= 1, got {hold_steps}")
        self.task, self.obs_type, self.image_size, self.render_mode = task, obs_type, image_size, render_mode
        self.hold_steps = hold_steps
        self._rs: FrankaTableTask = self._make_task(
            camera_size=image_size, use_camera_obs=obs_type != "state", cheap_render=cheap_render
        )
        spaces = {"agent_pos": gym.spaces.Box(-np.inf, np.inf, (7,), np.float32)}
        if obs_type != "pixels":
            spaces["environment_state"] = gym.spaces.Box(-np.inf, np.inf, (self.ENV_STATE_DIM,), np.float32)
        if obs_type != "state":
            img = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
            spaces["pixels"] = gym.spaces.Dict({cam: img for cam in CAMERAS})
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)
        self._raw: dict = {}
        self._held = 0

    # ------------------------------------------------------------------------------------------- hooks
    def _make_task(self, **kw) -> FrankaTableTask:
        raise NotImplementedError

    def _sample_start(self, rng: np.random.Generator) -> StartState:
        raise NotImplementedError

    def _configure_episode(self, seed: int | None, options: dict) -> None:
        """Variant-specific hidden parameters (barrier, object); from streams other than the start state's."""

    def _environment_state(self) -> np.ndarray:
        raise NotImplementedError

    def _lifted(self) -> bool:
        raise NotImplementedError

    def _task_info(self) -> dict:
        return {}

    # ----------------------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # LeRobot's rollout passes its own bookkeeping options (``lerobot_new_rollout``); they are not ours
        options = {k: v for k, v in (options or {}).items() if not k.startswith("lerobot_")}
        self._configure_episode(seed, options)
        self._rs.start_state = self._sample_start(self.np_random)
        self._raw = self._rs.reset()
        self._held = 0
        return self._obs(), self._info(clipped=False)

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (7,):
            raise ValueError(f"action must have shape (7,) = [pos(3), rotvec(3), gripper], got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"action contains NaN or inf: {action}")
        clipped = np.clip(action, ACTION_LOW, ACTION_HIGH)
        rs_action = np.concatenate([clipped[:3], tool_to_world_rotvec(clipped[3:6]), clipped[6:]])
        self._raw = self._rs.step(rs_action)[0]
        self._held = self._held + 1 if self._lifted() else 0
        info = self._info(clipped=not np.array_equal(clipped, action))
        return self._obs(), float(info["is_success"]), bool(info["is_success"]), False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if "agentview_image" in self._raw:
            return self._raw["agentview_image"][::-1].copy()
        self._rs.make_render_current()
        return self._rs.sim.render(camera_name=CAMERAS["agentview"], width=self.image_size, height=self.image_size)[
            ::-1
        ].copy()

    def close(self) -> None:
        self._rs.close()

    # ----------------------------------------------------------------------------------------- helpers
    def eef_state(self) -> np.ndarray:
        pos, mat = self._rs.controller_frame()
        return np.concatenate([pos, world_matrix_to_tool_rotvec(mat), [self._rs.gripper_width()]]).astype(np.float32)

    def _obs(self) -> dict:
        obs = {"agent_pos": self.eef_state()}
        if self.obs_type != "pixels":
            obs["environment_state"] = self._environment_state().astype(np.float32)
        if self.obs_type != "state":
            obs["pixels"] = {cam: self._raw[f"{rs}_image"][::-1].copy() for cam, rs in CAMERAS.items()}
        return obs

    def _info(self, clipped: bool) -> dict:
        return {"is_success": self._held >= self.hold_steps, "action_clipped": clipped} | self._task_info()
