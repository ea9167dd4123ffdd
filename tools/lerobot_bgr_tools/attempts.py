"""What the attempts of an episode did, from ``results.json`` episodes (:class:`~lerobot_bgr_tools.evaluate.
EpisodeOutcome` dicts): where each attempt ended, how far apart consecutive attempts went, which CaddyGrasp
affordance each went for, how first attempts and retries fared, and which base successes a method cut."""

from __future__ import annotations

import itertools

import numpy as np

from lerobot_bgr_envs.caddy_geometry import AFFORDANCE_NAMES, nearest_affordance, to_caddy_frame


def end_points(episode: dict) -> list:
    """Where an episode's attempts ended: each trigger's end-effector position, then the success point if any."""
    return list(episode["attempt_points"]) + ([episode["success_point"]] if episode.get("success_point") else [])


def attempt_gaps(episode: dict) -> list[float]:
    """Horizontal distances (m) between an episode's consecutive attempt end points: each trigger's end-effector
    position, then the success point if any (the paper's Fig. exp2, right: farther apart = more diverse)."""
    pts = end_points(episode)
    return [float(np.hypot(a[0] - b[0], a[1] - b[1])) for a, b in itertools.pairwise(pts)]


def mean_attempt_gap(per_model: list[list[dict]]) -> tuple[float | None, int]:
    """Mean of :func:`attempt_gaps` over all episodes of all model seeds, and how many gaps it averages."""
    gaps = [g for model in per_model for ep in model for g in attempt_gaps(ep)]
    return (float(np.mean(gaps)) if gaps else None), len(gaps)


def caddy_frame_points(episode: dict) -> list[np.ndarray]:
    """An episode's attempt end points (:func:`attempt_gaps`) as (x, y) in the caddy's frame (yaw only), from the
    ``start_env_state`` CaddyGrasp records: caddy x, y, z, cos(yaw), sin(yaw)."""
    st = episode.get("start_env_state")
    if not st or len(st) < 5:
        raise ValueError("the episode has no CaddyGrasp start_env_state [x, y, z, cos yaw, sin yaw]")
    return [to_caddy_frame(st, p) for p in end_points(episode)]


def affordance_outcomes(per_model: list[list[dict]]) -> dict[str, list[int]]:
    """``{affordance: [successful attempts, attempts]}`` over CaddyGrasp episodes, each attempt assigned to the
    affordance horizontally nearest its end point (a trigger's end-effector position, or the success point).

    Says where retries went and how often going there worked: skew can only add successes if the affordances it
    steers toward are ones the base can grasp. An episode's last attempt, cut by the horizon, has no end point.
    """
    out = {name: [0, 0] for name in AFFORDANCE_NAMES}
    for model in per_model:
        for ep in model:
            pts = caddy_frame_points(ep)
            for i, p in enumerate(pts):
                name = nearest_affordance(p)
                out[name][1] += 1
                out[name][0] += int(bool(ep.get("success_point")) and i == len(pts) - 1)
    return out


def attempt_outcomes(per_model: list[list[dict]]) -> dict[str, list[int]]:
    """``{"first": [k, n], "retries": [k, n]}``: first attempts (before any recovery) that succeeded, of all
    episodes, and retries (an attempt after a recovery) that succeeded, of all recoveries.

    ``first`` well below the base's success points at triggers that stopped attempts which might have succeeded
    (only roughly: once any env of a batch triggers, the others' random draws differ from the base's run);
    ``retries`` says how well the retries then did.
    """
    eps = [e for model in per_model for e in model]
    return {
        "first": [sum(e["success"] and e["recoveries"] == 0 for e in eps), len(eps)],
        "retries": [sum(e["success"] and e["recoveries"] > 0 for e in eps), sum(e["recoveries"] for e in eps)],
    }


def attempt_lengths(episode: dict) -> list[float]:
    """Policy steps of each attempt that a trigger ended (the first from the start, the others from the end of the
    preceding recovery); the recovery length is the episode's recovery steps spread evenly over its recoveries."""
    t = episode["trigger_steps"]
    if not t:
        return []
    recovery = (episode["steps"] - episode["policy_steps"]) / episode["recoveries"]
    return [float(t[0])] + [float(b - a - recovery) for a, b in itertools.pairwise(t)]


def cut_successes(method: list[list[dict]], base: list[list[dict]]) -> list[tuple[int, int]]:
    """``(first trigger, base's success step)`` for every matched start state that the base solved and where the
    method triggered before the base's success step: successes the method may have cut (its first attempt is the
    base's own only until the batch's first trigger moves the random draws)."""
    done = {(m, e["seed"]): e for m, eps in enumerate(base) for e in eps}
    out = []
    for m, eps in enumerate(method):
        for e in eps:
            b = done[(m, e["seed"])]
            if b["success"] and e["trigger_steps"] and e["trigger_steps"][0] < b["steps"]:
                out.append((e["trigger_steps"][0], b["steps"]))
    return out


def failure_kinds(per_model: list[list[dict]]) -> dict[str, int] | None:
    """How the cut attempts split by whether they had commanded a grasp and whether the env had flagged a
    failure in them: ``{"grasped, flagged": n, "grasped, unflagged": n, "not grasped, flagged": n, ...}``.

    The measurement behind ``skew.avoid=before_grasp``: that rule pays where the flagged failures (on
    CaddyGrasp-test, a barrier over a blocked handle) are the ones cut before a grasp. ``None`` for records
    written before episodes kept ``attempt_grasped`` / ``attempt_flagged``."""
    eps = [e for model in per_model for e in model]
    if not eps or any("attempt_grasped" not in e for e in eps):
        return None
    out = {f"{g}, {f}": 0 for g in ("grasped", "not grasped") for f in ("flagged", "unflagged")}
    for e in eps:
        for g, f in zip(e["attempt_grasped"], e["attempt_flagged"], strict=True):
            out[f"{'grasped' if g else 'not grasped'}, {'flagged' if f else 'unflagged'}"] += 1
    return out
