"""SimObjectLift (paper Section 5.1): lift one object per episode, from a seeded catalogue (see ``objects``)."""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import (
    BallObject,
    BottleObject,
    BoxObject,
    CompositeObject,
    CylinderObject,
    MilkObject,
)
from robosuite.utils.mjcf_utils import add_to_dict

from lerobot_bgr_envs.franka_env import FrankaGymEnv
from lerobot_bgr_envs.objects import SPLITS, ObjectSpec, catalogue, lookup
from lerobot_bgr_envs.robosuite_task import FrankaTableTask, StartState

TASKS = SPLITS
LIFT_HEIGHT = 0.06
BUILTINS = {"milk": MilkObject, "bottle": BottleObject}


def build_object(spec: ObjectSpec, name: str = "object"):
    friction = (spec.friction, 0.005, 0.0001)
    rgba = list(spec.rgba)
    d = spec.dims
    if spec.kind in BUILTINS:
        return BUILTINS[spec.kind](name=name)
    if spec.kind == "box":
        return BoxObject(name=name, size=list(d), density=spec.density, friction=friction, rgba=rgba)
    if spec.kind == "cylinder":
        return CylinderObject(name=name, size=list(d), density=spec.density, friction=friction, rgba=rgba)
    if spec.kind == "ball":
        return BallObject(name=name, size=list(d), density=spec.density, friction=friction, rgba=rgba)
    half = spec.half_extents
    g: dict = {}

    def part(gtype, size, pos, quat=None):
        n = len(g.get("geom_types", []))
        add_to_dict(g, geom_types=gtype, geom_sizes=list(size), geom_locations=list(pos), geom_quats=quat,
                    geom_frictions=friction, geom_rgbas=rgba, geom_names=f"g{n}")  # fmt: skip

    if spec.kind == "capsule":  # lying along x
        part("capsule", (d[0], d[1]), (0, 0, 0), (0.7071068, 0, 0.7071068, 0))
    elif spec.kind == "tee":
        part("box", (d[0], d[1], d[2]), (0, -half[1] + d[1], 0))
        part("box", (d[1], d[3], d[2]), (0, -half[1] + 2 * d[1] + d[3], 0))
    elif spec.kind == "dumbbell":
        part("box", (d[0], d[1], d[1]), (0, 0, 0))
        for s in (-1, 1):
            part("box", (d[2], d[2], d[2]), (s * (d[0] + d[2]), 0, 0))
    else:
        raise ValueError(f"unknown object kind {spec.kind!r}")
    return CompositeObject(
        name=name, total_size=list(half), locations_relative_to_center=True, density=spec.density, **g
    )


class SimObjectLiftTask(FrankaTableTask):
    """robosuite task with one object; changing :attr:`spec` rebuilds the model at the next reset."""

    def __init__(self, spec: ObjectSpec, **kw) -> None:
        self.spec = spec
        self._built_spec: ObjectSpec | None = None
        super().__init__(**kw)

    def _add_objects(self) -> list:
        self.obj = build_object(self.spec)
        self._built_spec = self.spec
        return [self.obj]

    def reset(self):
        self.hard_reset = self.spec != self._built_spec  # a new object means a new MJCF model
        return super().reset()

    def _place_objects(self, start: StartState) -> None:
        bottom = -self.obj.bottom_offset[2] if self.spec.kind in BUILTINS else self.spec.half_extents[2]
        pos = np.array([start.object_pos[0], start.object_pos[1], self.table_top + bottom + 0.002])
        self.set_free_pose(self.obj.joints[0], pos, start.object_yaw)
        model = self.sim.model
        for gid in self.object_geom_ids():
            model.geom_friction[gid, 0] = self.spec.friction
            model.geom_priority[gid] = self.spec.priority
        if self.spec.kind in BUILTINS and self.spec.density is not None:
            raise ValueError("built-in meshes keep their own mass; give them density=None")

    def object_geom_ids(self) -> list[int]:
        bid = self.sim.model.body_name2id(self.obj.root_body)
        return [g for g in range(self.sim.model.ngeom) if self.sim.model.geom_bodyid[g] == bid]

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        bid = self.sim.model.body_name2id(self.obj.root_body)
        return self.sim.data.body_xpos[bid].copy(), self.sim.data.body_xquat[bid].copy()

    def half_extents(self) -> np.ndarray:
        if self.spec.kind in BUILTINS:
            r, top, bottom = self.obj.horizontal_radius, self.obj.top_offset[2], self.obj.bottom_offset[2]
            return np.array([r, r, (top - bottom) / 2])
        return self.spec.half_extents

    def object_bottom(self) -> float:
        """Height of the object's lowest point (as placed upright; the body frame of a mesh is not its centre)."""
        z = self.object_pose()[0][2]
        return float(z + self.obj.bottom_offset[2] if self.spec.kind in BUILTINS else z - self.spec.half_extents[2])

    def _check_success(self) -> bool:
        return bool(
            self.object_bottom() > self.table_top + LIFT_HEIGHT and self._check_grasp(self.gripper_geoms(), self.obj)
        )


class SimObjectLiftEnv(FrankaGymEnv):
    """SimObjectLift: ``task`` = ``train`` / ``test`` / ``adversarial`` object split.

    The episode's object is drawn from the split by the seed (or given: ``options={"object_id": ...}``), from
    a stream separate from the start state's. ``objects`` (catalogue ids) replaces the split's list, e.g. with
    the adversarial set that ``lerobot-bgr select-adversarial`` picked for a trained base policy.
    ``environment_state`` = object position (3), quaternion wxyz (4), half extents (3). Success: lifted 6 cm off
    the table and held for ``hold_steps`` steps.
    """

    TASKS = TASKS
    ENV_STATE_DIM = 10
    task_description = "lift the object"

    def __init__(self, task: str = "train", objects: tuple[str, ...] | None = None, **kw) -> None:
        if task not in TASKS:
            raise ValueError(f"unknown task variant {task!r} for SimObjectLiftEnv; expected one of {TASKS}")
        if objects is not None and not len(objects):
            raise ValueError("objects is empty: give catalogue ids, or None for the split's own objects")
        self.objects = catalogue(task) if objects is None else tuple(lookup(i) for i in objects)
        self._first = self.objects[0]
        super().__init__(task, **kw)

    def _make_task(self, **kw) -> SimObjectLiftTask:
        return SimObjectLiftTask(self._first, **kw)

    @property
    def object_spec(self) -> ObjectSpec:
        return self._rs.spec

    def _sample_start(self, rng: np.random.Generator) -> StartState:
        return StartState(
            joint_noise=rng.normal(0.0, 0.02, 7),
            object_pos=np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.08, 0.08), 0.0]),
            object_yaw=float(rng.uniform(-np.pi / 2, np.pi / 2)),
        )

    def _configure_episode(self, seed, options) -> None:
        object_id = options.pop("object_id", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; SimObjectLiftEnv takes 'object_id'")
        if object_id is not None:
            self._rs.spec = lookup(object_id)
        else:
            # a seedless reset (a vector env's autoreset) continues the env's own stream, never fresh entropy:
            # otherwise one autoreset episode would change every later random draw of a batched rollout
            rng = self.np_random if seed is None else np.random.default_rng(seed + 7919)
            self._rs.spec = self.objects[rng.integers(len(self.objects))]

    def object_frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre, rotation matrix and half extents of the object (for the scripted expert)."""
        from scipy.spatial.transform import Rotation

        pos, quat = self._rs.object_pose()
        mat = Rotation.from_quat(quat, scalar_first=True).as_matrix()
        if self.object_spec.kind in BUILTINS:  # a mesh's body frame sits off its centre
            pos = pos + mat[:, 2] * (self._rs.obj.top_offset[2] + self._rs.obj.bottom_offset[2]) / 2
        return pos, mat, self._rs.half_extents()

    def _environment_state(self) -> np.ndarray:
        pos, quat = self._rs.object_pose()
        return np.concatenate([pos, quat, self._rs.half_extents()])

    def _lifted(self) -> bool:
        return self._rs._check_success()

    def _task_info(self) -> dict:
        # "failure" (for detection delays only): the fingers closed on nothing — a misgrasp
        empty = self._rs.gripper_width() < 0.004 and not self._rs._check_grasp(self._rs.gripper_geoms(), self._rs.obj)
        return {"object_id": self._rs.spec.id, "failure": bool(empty)}


def make_env(
    task: str = "train", obs_type: str = "state", image_size: int = 84, control: str = "ee"
) -> SimObjectLiftEnv:
    """The collection entry point (``lerobot-bgr collect --env bgr_objectlift``); ``control="joint"`` records
    demos for a joint-position policy: the expert drives end-effector targets and each step is labelled with
    the joint positions it reached."""
    if control == "joint":
        return SimObjectLiftEnv(task=task, obs_type=obs_type, image_size=image_size, relabel_joints=True)
    return SimObjectLiftEnv(task=task, obs_type=obs_type, image_size=image_size, control=control)
