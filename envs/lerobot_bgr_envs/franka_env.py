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
CONTROLS = ("ee", "joint")  # absolute end-effector targets, or absolute joint positions (+ gripper either way)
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
        control: str = "ee",
        relabel_joints: bool = False,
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
        if control not in CONTROLS:
            raise ValueError(f"control must be one of {CONTROLS}, got {control!r}")
        if relabel_joints and control != "ee":
            raise ValueError("relabel_joints records joint demos from the end-effector-controlled env (control='ee')")
        self.task, self.obs_type, self.image_size, self.render_mode = task, obs_type, image_size, render_mode
        self.hold_steps, self.control, self.relabel_joints = hold_steps, control, relabel_joints
        self._rs: FrankaTableTask = self._make_task(
            camera_size=image_size, use_camera_obs=obs_type != "state", cheap_render=cheap_render, control=control
        )
        joints = control == "joint" or relabel_joints  # the state (and actions) a joint policy sees
        spaces = {"agent_pos": gym.spaces.Box(-np.inf, np.inf, (8 if joints else 7,), np.float32)}
        if obs_type != "pixels":
            spaces["environment_state"] = gym.spaces.Box(-np.inf, np.inf, (self.ENV_STATE_DIM,), np.float32)
        if obs_type != "state":
            img = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
            spaces["pixels"] = gym.spaces.Dict({cam: img for cam in CAMERAS})
        self.observation_space = gym.spaces.Dict(spaces)
        lo, hi = self._rs.joint_limits()
        joint_space = gym.spaces.Box(
            np.append(lo, -1.0).astype(np.float32), np.append(hi, 1.0).astype(np.float32), dtype=np.float32
        )
        ee_space = gym.spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)
        self.action_space = joint_space if control == "joint" else ee_space
        # relabel_joints: the expert drives end-effector targets, and each recorded step's action is the joint
        # positions that step reached plus its gripper command (record_demos reads action_label)
        self.label_space = joint_space if relabel_joints else self.action_space
        self.action_label: np.ndarray | None = None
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
        layout = "[joints(7), gripper]" if self.control == "joint" else "[pos(3), rotvec(3), gripper]"
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape} = {layout}, got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"action contains NaN or inf: {action}")
        clipped = np.clip(action, self.action_space.low, self.action_space.high)
        if self.control == "joint":
            rs_action = clipped
        else:
            rs_action = np.concatenate([clipped[:3], tool_to_world_rotvec(clipped[3:6]), clipped[6:]])
        self._raw = self._rs.step(rs_action)[0]
        if self.relabel_joints:
            self.action_label = np.append(self._rs.joint_positions(), clipped[6]).astype(np.float32)
        self._held = self._held + 1 if self._lifted() else 0
        info = self._info(clipped=not np.array_equal(clipped, action))
        return self._obs(), float(info["is_success"]), bool(info["is_success"]), False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if "agentview_image" in self._raw:
            return self._raw["agentview_image"][::-1].copy()
        self._rs.ensure_renderer()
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

    @property
    def action_names(self) -> list[str]:
        """What each dim of the (recorded) actions is; the dataset keeps them."""
        if self.control == "joint" or self.relabel_joints:
            return [f"joint_{i}" for i in range(7)] + ["gripper"]
        return ["x", "y", "z", "rx", "ry", "rz", "gripper"]

    def joint_state(self) -> np.ndarray:
        """``[joint positions(7), gripper width]``: the state of the joint-controlled variant."""
        return np.append(self._rs.joint_positions(), self._rs.gripper_width()).astype(np.float32)

    def _obs(self) -> dict:
        joints = self.control == "joint" or self.relabel_joints
        obs = {"agent_pos": self.joint_state() if joints else self.eef_state()}
        if self.obs_type != "pixels":
            obs["environment_state"] = self._environment_state().astype(np.float32)
        if self.obs_type != "state":
            obs["pixels"] = {cam: self._raw[f"{rs}_image"][::-1].copy() for cam, rs in CAMERAS.items()}
        return obs

    def _info(self, clipped: bool) -> dict:
        return {"is_success": self._held >= self.hold_steps, "action_clipped": clipped} | self._task_info()
