"""The robosuite side shared by CaddyGrasp and SimObjectLift: a Panda at a table, absolute end-effector control
(or absolute joint positions, ``control="joint"``).

:class:`FrankaTableTask` is a ``ManipulationEnv`` whose start state comes from outside (the gymnasium wrapper
passes a seeded :class:`StartState` before each reset), so ``train`` and ``test`` variants of a task start
identically at one seed. robosuite's own joint noise uses the global numpy RNG and is therefore off.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from robosuite.controllers import load_composite_controller_config, load_part_controller_config
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.tasks import ManipulationTask

TABLE_FULL_SIZE = (0.8, 0.8, 0.05)
TABLE_OFFSET = np.array([0.0, 0.0, 0.8])
CAMERAS = {"agentview": "agentview", "eye_in_hand": "robot0_eye_in_hand"}  # our key -> robosuite camera


def absolute_pose_controller() -> dict:
    """BASIC composite controller taking absolute world-frame ``[pos, axis-angle]`` targets (robosuite 1.5)."""
    cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
    arm = cfg["body_parts"]["right"]
    arm["input_type"] = "absolute"
    arm["input_ref_frame"] = "world"
    return cfg


def joint_position_controller() -> dict:
    """BASIC composite controller with the arm on absolute joint-position targets (robosuite 1.5); kp 150 as the
    end-effector controller, so a joint policy tracks its targets about as briskly."""
    cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
    arm = load_part_controller_config(default_controller="JOINT_POSITION")
    arm.update(input_type="absolute", kp=150, gripper=cfg["body_parts"]["right"]["gripper"])
    cfg["body_parts"]["right"] = arm
    return cfg


CONTROLLERS = {"ee": absolute_pose_controller, "joint": joint_position_controller}

# MuJoCo's per-env arena (contacts, constraint rows, solver stack). robosuite's base.xml asks for njmax = nconmax
# = 5000, which MuJoCo 3 turns into a 1.3 GB arena, about 0.45 GB of it touched at each reset: ~0.6 GB of memory
# per env, so a batch of 8 envs held ~5 GB. The scripted experts' grasps use at most 0.11 MB of it (CaddyGrasp; 43
# contacts, 140 constraint rows); 64 MB leaves a margin of more than 500x. Physics does not depend on it.
ARENA_MEMORY: str | None = "64M"  # None: robosuite's own sizing (benchmarks/env_memory.py's baseline)


def make_cheap(model: ManipulationTask) -> None:
    """No multisample anti-aliasing and no reflections: ~4x cheaper offscreen frames (see docs/sim notes)."""
    visual = model.root.find("visual")
    if visual is None:
        visual = model.root.makeelement("visual", {})
        model.root.insert(0, visual)
    quality = visual.find("quality")
    if quality is None:
        quality = visual.makeelement("quality", {})
        visual.append(quality)
    quality.set("offsamples", "0")
    for material in model.root.iter("material"):
        material.set("reflectance", "0")


def set_arena_memory(model: ManipulationTask, memory: str) -> None:
    """Size MuJoCo's arena by ``<size memory=...>``, not robosuite's ``njmax`` / ``nconmax`` (see ARENA_MEMORY)."""
    size = model.root.find("size")
    if size is None:
        size = model.root.makeelement("size", {})
        model.root.insert(0, size)
    for legacy in ("njmax", "nconmax"):
        size.attrib.pop(legacy, None)
    size.set("memory", memory)


@dataclass
class StartState:
    """What a seed decides before the episode starts (shared by all variants of a task)."""

    joint_noise: np.ndarray = field(default_factory=lambda: np.zeros(7))
    object_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))  # on the table, relative to its centre
    object_yaw: float = 0.0


class FrankaTableTask(ManipulationEnv):
    """Panda + table; subclasses add objects in :meth:`_add_objects` and place them in :meth:`_place_objects`."""

    def __init__(
        self,
        *,
        camera_size: int = 84,
        use_camera_obs: bool = False,
        cheap_render: bool = True,
        control: str = "ee",
        **kw,
    ):
        if control not in CONTROLLERS:
            raise ValueError(f"control must be one of {tuple(CONTROLLERS)}, got {control!r}")
        self.cheap_render = cheap_render
        self.start_state = StartState()
        super().__init__(
            robots="Panda",
            controller_configs=CONTROLLERS[control](),
            gripper_types="default",
            initialization_noise=None,
            use_camera_obs=use_camera_obs,
            has_renderer=False,
            # a GL context only where cameras are observed; render() makes one on first use (ensure_renderer)
            has_offscreen_renderer=use_camera_obs,
            control_freq=20,
            ignore_done=True,
            hard_reset=False,
            camera_names=list(CAMERAS.values()),
            camera_heights=camera_size,
            camera_widths=camera_size,
            camera_depths=False,
            **kw,
        )

    # ---------------------------------------------------------------------------------------------- model
    def _add_objects(self) -> list:
        raise NotImplementedError

    def _load_model(self) -> None:
        super()._load_model()
        robot = self.robots[0].robot_model
        robot.set_base_xpos(robot.base_xpos_offset["table"](TABLE_FULL_SIZE[0]))
        arena = TableArena(table_full_size=TABLE_FULL_SIZE, table_offset=TABLE_OFFSET)
        arena.set_origin([0, 0, 0])
        objects = self._add_objects()
        self.model = ManipulationTask(
            mujoco_arena=arena, mujoco_robots=[r.robot_model for r in self.robots], mujoco_objects=objects
        )
        self._extend_model(self.model)
        if ARENA_MEMORY is not None:
            set_arena_memory(self.model, ARENA_MEMORY)
        if self.cheap_render:
            make_cheap(self.model)

    def _extend_model(self, model: ManipulationTask) -> None:
        """Hook for extra bodies (the caddy's barrier)."""

    # ------------------------------------------------------------------------------------------ rendering
    def ensure_renderer(self) -> None:
        """Create the offscreen GL context on first use. robosuite makes one per env at start-up whenever it may
        render; on a CPU machine (EGL in software) each holds about 0.45 GB, so a batch of 8 state-only envs used
        ~4.8 GB where ~1.3 GB do without (measured; docs/results.md). Frames come from the same kind of context."""
        if self.sim._render_context_offscreen is not None:
            return
        from robosuite.utils.binding_utils import MjRenderContextOffscreen

        self.has_offscreen_renderer = True  # robosuite's resets now keep (and configure) it
        ctx = MjRenderContextOffscreen(self.sim, device_id=self.render_gpu_device_id)  # registers itself with sim
        ctx.vopt.geomgroup[0] = 1 if self.render_collision_mesh else 0
        ctx.vopt.geomgroup[1] = 1 if self.render_visual_mesh else 0

    def make_render_current(self) -> None:
        """robosuite renders into whichever GL context is current; with several envs in one process (a
        SyncVectorEnv, tests) that is the last one created, and frames come out as garbage. Ours first."""
        ctx = getattr(getattr(self, "sim", None), "_render_context_offscreen", None)
        if ctx is not None:
            ctx.gl_ctx.make_current()

    def _update_observables(self, force: bool = False) -> None:
        self.make_render_current()
        super()._update_observables(force)

    def _get_observations(self, force_update: bool = False):
        self.make_render_current()
        return super()._get_observations(force_update)

    def _destroy_sim(self) -> None:
        # robosuite frees the MuJoCo render context's GL objects in whatever context is current: make it ours,
        # or closing (or hard-resetting) one env deletes another env's framebuffers
        self.make_render_current()
        super()._destroy_sim()

    # ---------------------------------------------------------------------------------------------- reset
    def _reset_internal(self) -> None:
        super()._reset_internal()
        robot = self.robots[0]
        qpos = np.asarray(robot.init_qpos) + self.start_state.joint_noise
        self.sim.data.qpos[robot._ref_joint_pos_indexes] = qpos
        self._place_objects(self.start_state)
        self.sim.forward()

    def _place_objects(self, start: StartState) -> None:
        raise NotImplementedError

    def set_free_pose(self, joint: str, pos: np.ndarray, yaw: float) -> None:
        quat_wxyz = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        self.sim.data.set_joint_qpos(joint, np.concatenate([pos, quat_wxyz]))

    def reward(self, action=None) -> float:
        return float(self._check_success())

    # ----------------------------------------------------------------------------------------- robot state
    @property
    def table_top(self) -> float:
        return float(TABLE_OFFSET[2])

    def controller_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Position and rotation matrix of the frame the absolute controller tracks."""
        ctrl = self.robots[0].part_controllers["right"]
        site = self.sim.model.site_name2id(ctrl.ref_name)
        return self.sim.data.site_xpos[site].copy(), self.sim.data.site_xmat[site].reshape(3, 3).copy()

    def joint_positions(self) -> np.ndarray:
        robot = self.robots[0]
        return self.sim.data.qpos[robot._ref_joint_pos_indexes].copy()

    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        robot = self.robots[0]
        ranges = self.sim.model.jnt_range[[self.sim.model.joint_name2id(j) for j in robot.robot_joints]]
        return ranges[:, 0].copy(), ranges[:, 1].copy()

    def gripper_width(self) -> float:
        robot = self.robots[0]
        q = self.sim.data.qpos[robot._ref_gripper_joint_pos_indexes["right"]]
        return float(abs(q[0] - q[1]))

    def gripper_geoms(self):
        return self.robots[0].gripper["right"]
