"""CaddyGrasp (paper Section 5.1): lift a shower caddy by any of its five affordances.

``test`` adds the paper's perturbation: an invisible barrier "acts like another wall, preventing the grippers
from reaching around the affordance" for two affordances. Each barrier is a mocap slab above its affordance:
fully transparent, in a geom group no camera shows, excluded from contact with the caddy (it stops the robot,
never pushes the caddy), colliding with the gripper only (so the forearm reaching over a blocked centre
handle toward a free rim is not stopped), and absent from every observation.
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import CompositeObject
from robosuite.utils.mjcf_utils import add_to_dict

from lerobot_bgr_envs.caddy_geometry import (
    AFFORDANCE_NAMES,
    AFFORDANCES,
    DEFAULT_BLOCKED,
    DENSITY,
    HANDLE_TOP,
    TAB,
    TRAY,
    WALL,
    Affordance,
)
from lerobot_bgr_envs.franka_env import FrankaGymEnv
from lerobot_bgr_envs.robosuite_task import FrankaTableTask, StartState

TASKS = ("train", "test")
# A barrier is a thin slab over its affordance: wider than the open fingers across (they straddle the part),
# as long as the part plus a finger width, ``BARRIER_CLEARANCE`` above the grasp point. Small and low, so it
# stops fingers reaching around that affordance but not the arm on its way to another one. At 5 cm the centre
# handle's slab topped out 1.3 cm above the start pose, and a trained base policy, which rises less cleanly than
# the expert, touched it with the end effector at z = 1.03 m on its way across to the right rim (seeds it lifted
# by that rim on train); at 3 cm it tops out below the start pose and still sits 1.2 cm above the handle's top,
# so the fingers cannot straddle it.
BARRIER_HALF_WIDTH, BARRIER_HALF_HEIGHT, BARRIER_MARGIN = 0.06, 0.01, 0.015
BARRIER_CLEARANCE = 0.03
GRIPPER_ONLY_BIT = 2  # contact bit that only the gripper's collision geoms carry
PARKED = np.array([0.0, 0.0, -5.0])  # unused barriers wait far below the floor


def caddy_object(name: str = "caddy") -> CompositeObject:
    half = np.array([TRAY[0], TRAY[1] + 2 * TAB[1], HANDLE_TOP / 2])
    g: dict = {}

    def box(size, pos, gname, rgba=(0.85, 0.85, 0.9, 1.0)):
        # CompositeObject positions are relative to the bounding-box centre; ours to the bottom centre
        add_to_dict(
            g,
            geom_types="box",
            geom_sizes=list(size),
            geom_locations=[pos[0], pos[1], pos[2] - half[2]],
            geom_names=gname,
            geom_rgbas=list(rgba),
            geom_frictions=(1.0, 0.005, 0.0001),
        )

    box((TRAY[0], TRAY[1], WALL), (0, 0, WALL), "base")
    for sign, side in ((-1, "left"), (1, "right")):
        box((WALL, TRAY[1], TRAY[2]), (sign * (TRAY[0] - WALL), 0, TRAY[2]), f"{side}_rim", (0.3, 0.55, 0.85, 1))
        box((TRAY[0], WALL, TRAY[2]), (0, sign * (TRAY[1] - WALL), TRAY[2]), f"{side}_end_wall")
        box(TAB, (0, sign * (TRAY[1] + TAB[1]), 2 * TRAY[2] - 0.012), f"{side}_end_handle", (0.9, 0.5, 0.2, 1))
        post_h = (HANDLE_TOP - 2 * WALL) / 2
        box((0.006, 0.006, post_h), (0, sign * 0.06, 2 * WALL + post_h), f"{side}_post", (0.2, 0.7, 0.3, 1))
    box((0.008, 0.066, 0.008), (0, 0, HANDLE_TOP - 0.008), "center_handle", (0.2, 0.7, 0.3, 1))
    return CompositeObject(name=name, total_size=list(half), locations_relative_to_center=True, density=DENSITY, **g)


class CaddyGraspTask(FrankaTableTask):
    """robosuite task: the caddy on the table plus one (parked or placed) barrier mocap per affordance."""

    def __init__(self, **kw) -> None:
        self.blocked: tuple[str, ...] = ()
        super().__init__(**kw)

    def _add_objects(self) -> list:
        self.caddy = caddy_object()
        return [self.caddy]

    def _extend_model(self, model) -> None:
        # Barriers touch the gripper only (hand, fingers): a wall around the affordance, not a ceiling that
        # the forearm hits on its way to another one. The gripper's collision geoms get the extra contype bit.
        for geom in model.worldbody.iter("geom"):
            name = geom.get("name", "")
            if name.startswith(self.robots[0].gripper["right"].naming_prefix) and geom.get("contype", "1") != "0":
                geom.set("contype", str(1 | GRIPPER_ONLY_BIT))
        worldbody, contact = model.worldbody, model.root.find("contact")
        if contact is None:
            contact = model.root.makeelement("contact", {})
            model.root.append(contact)
        for aff, half_len in ((a.name, a.half_length) for a in AFFORDANCES):
            body = worldbody.makeelement("body", {"name": f"barrier_{aff}", "mocap": "true", "pos": "0 0 -5"})
            body.append(
                body.makeelement(
                    "geom",
                    {
                        "name": f"barrier_{aff}_geom",
                        "type": "box",
                        "size": f"{BARRIER_HALF_WIDTH} {half_len + BARRIER_MARGIN} {BARRIER_HALF_HEIGHT}",
                        "rgba": "0 0 0 0",
                        "group": "3",
                        "contype": "0",
                        "conaffinity": str(GRIPPER_ONLY_BIT),
                    },
                )
            )
            worldbody.append(body)
            contact.append(contact.makeelement("exclude", {"body1": f"barrier_{aff}", "body2": self.caddy.root_body}))

    def _place_objects(self, start: StartState) -> None:
        pos = np.array([start.object_pos[0], start.object_pos[1], self.table_top + HANDLE_TOP / 2 + 0.001])
        self.set_free_pose(self.caddy.joints[0], pos, start.object_yaw)
        self.sim.forward()
        for aff in AFFORDANCES:
            mocap = self.sim.model.body_mocapid[self.sim.model.body_name2id(f"barrier_{aff.name}")]
            if aff.name in self.blocked:
                self.sim.data.mocap_pos[mocap] = self.affordance_world(aff) + [0, 0, BARRIER_CLEARANCE]
                yaw = start.object_yaw
                self.sim.data.mocap_quat[mocap] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            else:
                self.sim.data.mocap_pos[mocap] = PARKED

    # -------------------------------------------------------------------------------------------- state
    def caddy_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Bottom-centre position and rotation matrix of the caddy."""
        bid = self.sim.model.body_name2id(self.caddy.root_body)
        mat = self.sim.data.body_xmat[bid].reshape(3, 3)
        return self.sim.data.body_xpos[bid] - mat[:, 2] * (HANDLE_TOP / 2), mat.copy()

    def affordance_world(self, aff: Affordance) -> np.ndarray:
        pos, mat = self.caddy_pose()
        return pos + mat @ np.asarray(aff.point)

    def barrier_contact(self) -> bool:
        ids = {self.sim.model.geom_name2id(f"barrier_{a}_geom") for a in self.blocked}
        data = self.sim.data
        return any(data.contact[i].geom1 in ids or data.contact[i].geom2 in ids for i in range(data.ncon))

    def _check_success(self) -> bool:
        return bool(
            self.caddy_pose()[0][2] > self.table_top + 0.08 and self._check_grasp(self.gripper_geoms(), self.caddy)
        )


class CaddyGraspEnv(FrankaGymEnv):
    """CaddyGrasp: ``task`` ``train`` (all affordances free) or ``test`` (``blocked`` behind invisible walls).

    ``environment_state`` = caddy bottom-centre position (3) and yaw as (cos, sin) (2). Success: the caddy is
    8 cm above the table and in the gripper for ``hold_steps`` steps. ``options={"blocked": [...]}`` at reset
    overrides the blocked affordances for one episode.
    """

    TASKS = TASKS
    ENV_STATE_DIM = 5
    task_description = "lift the shower caddy"

    def __init__(self, task: str = "train", blocked: tuple[str, ...] | None = None, **kw) -> None:
        self.default_blocked = self._check_blocked(DEFAULT_BLOCKED if blocked is None else blocked)
        super().__init__(task, **kw)
        self._stuck = 0

    @staticmethod
    def _check_blocked(blocked) -> tuple[str, ...]:
        blocked = tuple(blocked)
        unknown = [b for b in blocked if b not in AFFORDANCE_NAMES]
        if unknown:
            raise ValueError(f"unknown caddy affordance(s) {unknown}; expected names from {AFFORDANCE_NAMES}")
        if len(set(blocked)) >= len(AFFORDANCE_NAMES):
            raise ValueError("blocking every affordance leaves no way to succeed")
        return blocked

    def _make_task(self, **kw) -> CaddyGraspTask:
        return CaddyGraspTask(**kw)

    def _sample_start(self, rng: np.random.Generator) -> StartState:
        return StartState(
            joint_noise=rng.normal(0.0, 0.02, 7),
            object_pos=np.array([rng.uniform(0.0, 0.08), rng.uniform(-0.06, 0.06), 0.0]),
            object_yaw=float(rng.uniform(-np.pi / 8, np.pi / 8)),
        )

    def _configure_episode(self, seed, options) -> None:
        blocked = self._check_blocked(options.pop("blocked", self.default_blocked))
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; CaddyGraspEnv takes 'blocked'")
        self._rs.blocked = blocked if self.task == "test" else ()
        self._stuck = 0

    @property
    def blocked(self) -> tuple[str, ...]:
        return self._rs.blocked

    def affordance_points(self) -> dict[str, np.ndarray]:
        return {a.name: self._rs.affordance_world(a) for a in AFFORDANCES}

    def _environment_state(self) -> np.ndarray:
        pos, mat = self._rs.caddy_pose()
        return np.concatenate([pos, mat[:2, 0] / max(np.linalg.norm(mat[:2, 0]), 1e-9)])

    def _lifted(self) -> bool:
        return self._rs._check_success()

    def _task_info(self) -> dict:
        # contact flickers step to step, so "failure" (for detection delays only) latches for 10 steps
        self._stuck = 10 if self._rs.blocked and self._rs.barrier_contact() else max(self._stuck - 1, 0)
        return {"failure": self._stuck > 0, "blocked": list(self._rs.blocked)}


def make_env(task: str = "train", obs_type: str = "state", image_size: int = 84, control: str = "ee") -> CaddyGraspEnv:
    """The collection entry point (``lerobot-bgr collect --env bgr_caddy``); ``control="joint"`` records demos for
    a joint-position policy: the expert drives end-effector targets and each step is labelled with the joint
    positions it reached."""
    if control == "joint":
        return CaddyGraspEnv(task=task, obs_type=obs_type, image_size=image_size, relabel_joints=True)
    return CaddyGraspEnv(task=task, obs_type=obs_type, image_size=image_size, control=control)
