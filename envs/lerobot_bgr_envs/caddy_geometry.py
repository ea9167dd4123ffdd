"""CaddyGrasp's geometry in the caddy's frame, importable without robosuite (reports, benchmarks, plots).

The env (:mod:`lerobot_bgr_envs.caddy`) builds the caddy and its barriers from these numbers; the benchmark report
puts attempt end points in this frame to say which affordance an attempt went for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_BLOCKED = ("center_handle", "left_end_handle")  # the paper blocks two; which two it does not say

# Caddy geometry (metres, caddy frame: origin at the bottom centre, x across, y along the tray)
TRAY = (0.10, 0.16, 0.035)  # half sizes of the tray (20 x 32 x 7 cm)
WALL = 0.005
HANDLE_TOP = 0.17  # centre carry handle height
TAB = (0.015, 0.04, 0.008)  # half sizes of the pan-style end handles
DENSITY = 170.0  # ~0.26 kg in total: light enough that end-handle grasps do not roll out of the pinch


@dataclass(frozen=True)
class Affordance:
    """A grasp: point in the caddy frame; fingers close along the caddy's x axis at every affordance."""

    name: str
    point: tuple[float, float, float]
    half_length: float  # extent along the caddy's y axis (the barrier covers it)


AFFORDANCES = (
    Affordance("center_handle", (0.0, 0.0, HANDLE_TOP - 0.008), 0.066),
    Affordance("left_end_handle", (0.0, -(TRAY[1] + TAB[1]), 2 * TRAY[2] - 0.012), TAB[1]),
    Affordance("right_end_handle", (0.0, TRAY[1] + TAB[1], 2 * TRAY[2] - 0.012), TAB[1]),
    Affordance("left_rim", (-(TRAY[0] - WALL), 0.12, 2 * TRAY[2] - 0.02), 0.03),
    Affordance("right_rim", (TRAY[0] - WALL, -0.12, 2 * TRAY[2] - 0.02), 0.03),
)
AFFORDANCE_NAMES = tuple(a.name for a in AFFORDANCES)


def to_caddy_frame(caddy_state, point) -> np.ndarray:
    """World (x, y) of ``point`` in the frame of a caddy whose env state is [x, y, z, cos yaw, sin yaw]."""
    c, s_ = caddy_state[3], caddy_state[4]
    return np.array([[c, s_], [-s_, c]]) @ (np.asarray(point[:2]) - np.asarray(caddy_state[:2]))


def nearest_affordance(xy) -> str:
    """The affordance horizontally nearest a point in the caddy's frame."""
    anchors = np.array([a.point[:2] for a in AFFORDANCES])
    return AFFORDANCES[int(np.linalg.norm(anchors - np.asarray(xy), axis=1).argmin())].name
