"""The peer envs' test-time perturbation: an invisible, unobserved wall across the straight path from block to
goal that stops the carried block and nothing else.

It is added to the peer's own scene description (a ``mujoco.MjSpec`` of its XML), appended last so that every
body, joint, actuator, site and sensor id the peer's code holds stays valid, and given a collision bit of its
own that only the block shares: the arm, whose open jaws reach several centimetres sideways, picks and places
next to it freely, and the only strategy it defeats is carrying the block low.
"""

from __future__ import annotations

import mujoco
import numpy as np

NAME = "bgr_hidden_wall"


def compile_with_wall(spec: mujoco.MjSpec, old: mujoco.MjModel, half_size, block_geom: str, bit: int):
    """Compile ``spec`` (the peer's scene) with the wall added; copy the collision settings the peer changed on
    its compiled model ``old``. Returns (model, wall body id, wall geom id)."""
    body = spec.worldbody.add_body(name=NAME, pos=[0, 0, -1])
    body.add_geom(name=NAME, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half_size), rgba=[0, 0, 0, 0])
    new = spec.compile()
    for name in ("nq", "nv", "nu", "njnt", "nsite", "nsensor", "nmocap"):
        if getattr(new, name) != getattr(old, name):
            raise RuntimeError(f"the wall changed the peer model's {name}: not the scene layout this expects")
    if new.nbody != old.nbody + 1 or new.ngeom != old.ngeom + 1:
        raise RuntimeError("the wall was not appended as one body and one geom")
    if ((old.geom_contype | old.geom_conaffinity) & bit).any():
        raise RuntimeError(f"collision bit {bit} is in use in the peer's scene; the wall needs one of its own")
    n = old.ngeom
    new.geom_contype[:n], new.geom_conaffinity[:n] = old.geom_contype, old.geom_conaffinity
    wall, block = new.geom(NAME).id, new.geom(block_geom).id
    new.geom_contype[wall] = new.geom_conaffinity[wall] = bit
    new.geom_contype[block] |= bit
    new.vis.global_.offwidth, new.vis.global_.offheight = old.vis.global_.offwidth, old.vis.global_.offheight
    return new, new.body(NAME).id, wall


def place(model, data, body: int, block_xy, goal_xy, bottom_z: float, half_size, at: float = 0.5) -> None:
    """Stand the wall across the line from block to goal, ``at`` of the way, its bottom at ``bottom_z``."""
    d = np.asarray(goal_xy, float) - np.asarray(block_xy, float)
    model.body_pos[body] = [*(np.asarray(block_xy) + at * d), bottom_z + half_size[2]]
    yaw = np.arctan2(d[1], d[0])  # the box's thin x axis along the carry line
    model.body_quat[body] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    mujoco.mj_forward(model, data)


def touching(data, geom: int) -> bool:
    """Whether anything is in contact with the wall now."""
    return any(geom in (data.contact[i].geom1, data.contact[i].geom2) for i in range(data.ncon))
