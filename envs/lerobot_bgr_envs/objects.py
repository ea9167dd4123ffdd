"""SimObjectLift's object catalogue: deterministic, seeded, with train / test / adversarial splits.

The paper draws 100 training objects from Gazebo and ShapeNet; those meshes are not redistributable here, so
the catalogue mixes procedural shapes (box, cylinder, capsule, ball, tee, dumbbell) with robosuite's built-in
meshes (milk, bottle), with sizes, masses and friction drawn per object. ``train`` (100)
and ``test`` (10, held out) come from the same distribution, different draws. ``adversarial`` (10) is chosen
by construction, before any policy exists: heavy (4-8 g/cm^3), slippery (mu 0.12-0.25) objects whose geoms
carry ``priority=1`` so their friction, not the Panda pads' mu=2, governs the contact (MuJoCo otherwise takes
the max). Once a base policy exists, :func:`select_adversarial` implements the paper's procedure instead:
rank a pool of novel objects by the base policy's success and keep the hardest.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

SPLITS = ("train", "test", "adversarial")
SPLIT_SIZES = {"train": 100, "test": 10, "adversarial": 10}
SPLIT_SEEDS = {"train": 1000, "test": 2000, "adversarial": 3000, "pool": 4000}
PROCEDURAL = ("box", "cylinder", "capsule", "ball", "tee", "dumbbell")
BUILTIN = ("milk", "bottle")  # can, lemon, bread: their bounding sites misstate the mesh (grasps miss)
MAX_GRASP_WIDTH = 0.07  # Panda fingers open to 8 cm; leave a centimetre


@dataclass(frozen=True)
class ObjectSpec:
    """One object. ``dims`` are kind-specific half sizes (metres); ``density`` kg/m^3 (None: the mesh's own)."""

    id: str
    kind: str
    dims: tuple[float, ...]
    density: float | None
    friction: float
    priority: int = 0
    rgba: tuple[float, float, float, float] = (0.8, 0.3, 0.3, 1.0)

    @property
    def half_extents(self) -> np.ndarray:
        """Half sizes along the object frame's x, y, z as it rests on the table (procedural kinds)."""
        d = self.dims
        if self.kind == "box":
            return np.array(d)
        if self.kind == "cylinder":
            return np.array([d[0], d[0], d[1]])
        if self.kind == "capsule":  # lies along x
            return np.array([d[1] + d[0], d[0], d[0]])
        if self.kind == "ball":
            return np.array([d[0]] * 3)
        if self.kind == "tee":  # a bar (x) with a stem (y) on top, flat on the table
            return np.array([d[0], d[1] + d[3], d[2]])
        if self.kind == "dumbbell":  # a bar along x between two end blocks
            return np.array([d[0] + 2 * d[2], d[2], d[2]])
        raise ValueError(f"{self.kind!r} has no analytic extents (built-in meshes are measured in the sim)")


def _draw(rng: np.random.Generator, idx: int, prefix: str, hard: bool = False) -> ObjectSpec:
    kinds = ("box", "cylinder", "capsule", "tee", "dumbbell") if hard else PROCEDURAL + BUILTIN
    kind = str(kinds[rng.integers(len(kinds))])
    u = rng.uniform
    if kind == "box":
        dims = (u(0.015, 0.05), u(0.015, 0.03), u(0.015, 0.045))
    elif kind == "cylinder":
        dims = (u(0.015, 0.03), u(0.02, 0.05))
    elif kind == "capsule":
        dims = (u(0.012, 0.025), u(0.02, 0.05))
    elif kind == "ball":
        dims = (u(0.02, 0.03),)
    elif kind == "tee":
        dims = (u(0.03, 0.05), u(0.01, 0.015), u(0.012, 0.025), u(0.015, 0.03))
    elif kind == "dumbbell":
        dims = (u(0.03, 0.05), u(0.006, 0.01), u(0.015, 0.025))
    else:
        dims = ()
    if hard:
        density, friction = u(4000, 8000), u(0.12, 0.25)
    else:
        density = None if kind in BUILTIN else u(150, 800)
        friction = u(0.6, 1.2)
    rgba = tuple(float(c) for c in rng.uniform(0.15, 0.95, 3)) + (1.0,)
    return ObjectSpec(f"{prefix}{idx:03d}_{kind}", kind, tuple(float(x) for x in dims), density, float(friction),
                      priority=1 if hard else 0, rgba=rgba)  # fmt: skip


@functools.cache  # pure and immutable: lookup() and every env reset with an object_id reuse it
def catalogue(split: str) -> tuple[ObjectSpec, ...]:
    """The fixed objects of a split (same list on every machine and every call)."""
    if split not in SPLITS:
        raise ValueError(f"unknown SimObjectLift split {split!r}; expected one of {SPLITS}")
    rng = np.random.default_rng(SPLIT_SEEDS[split])
    return tuple(_draw(rng, i, split[:3], hard=split == "adversarial") for i in range(SPLIT_SIZES[split]))


@functools.cache
def candidate_pool(n: int = 50, hard_fraction: float = 0.5) -> tuple[ObjectSpec, ...]:
    """Novel objects (neither train nor test draws) from which :func:`select_adversarial` picks."""
    rng = np.random.default_rng(SPLIT_SEEDS["pool"])
    return tuple(_draw(rng, i, "pool", hard=bool(rng.uniform() < hard_fraction)) for i in range(n))


def select_adversarial(
    pool: Sequence[ObjectSpec], success_rate: Callable[[ObjectSpec], float], n: int = 10
) -> list[tuple[ObjectSpec, float]]:
    """The paper's selection: the ``n`` pool objects on which the base policy succeeds least (ties: pool order)."""
    if n > len(pool):
        raise ValueError(f"asked for {n} adversarial objects from a pool of {len(pool)}")
    scored = [(spec, float(success_rate(spec))) for spec in pool]
    return sorted(scored, key=lambda s: s[1])[:n]


def lookup(object_id: str, pool_size: int = 200) -> ObjectSpec:
    """The object with this id, from any split or the first ``pool_size`` candidate-pool draws."""
    if object_id.startswith("pool"):  # the pool's i-th draw does not depend on the pool's size
        specs = candidate_pool(pool_size)
    else:
        specs = tuple(spec for split in SPLITS for spec in catalogue(split))
    for spec in specs:
        if spec.id == object_id:
            return spec
    raise ValueError(
        f"unknown SimObjectLift object id {object_id!r}; ids look like 'tra007_box' or 'pool012_tee' (see catalogue()"
        " and candidate_pool())"
    )
