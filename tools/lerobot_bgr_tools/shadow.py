"""``lerobot-bgr calibrate --shadow``: ``progress_ratio`` from a shadow run's telemetry, with no new rollouts.

A shadow run (``--policy.judge=never --policy.telemetry_path=shadow.jsonl``, through ``lerobot-eval`` or
``lerobot-rollout`` on the user's own robot) lets the base act unchanged while the monitor scores every step and
logs the delta's upper bound. That log holds what a calibration needs: a successful episode is cut at ratio
``r`` iff some judged step's upper bound lies below ``r * k * rate``, so its score is
``min(upper bound) / (k * rate)`` — :func:`lerobot_bgr.calibration.min_progress_ratio` computed by the monitor
itself, online. The same conformal (or quantile) rule then picks the ratio from those scores.

What the log cannot say is which episodes succeeded (a real robot does not know): ``--successful-episodes``
names them, or points to ``lerobot-eval``'s ``eval_info.json``. One env per rollout (``lerobot-rollout``, or
``lerobot-eval --eval.batch_size=1``): a batched rollout steps an env on after its episode ended, and the log
cannot say where that was. Episodes are numbered from 0 in the order they ran, as ``lerobot-eval`` numbers them.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import torch

from lerobot_bgr.monitor import judge_mask
from lerobot_bgr.rules import DEFAULT_FALSE_TRIGGER_RATE


def read_shadow_log(path: Path) -> list[list[dict]]:
    """The log's episodes in order, each its records in step order. Refused: a log whose run cut an attempt (not
    a shadow run: the monitor restarts after a cut, so later steps are not the base's), one that holds an
    episode's step twice (two runs appended to one file), and one of batched rollouts (see the refusal)."""
    groups: dict[tuple[int, int], list[dict]] = defaultdict(list)
    lines = Path(path).read_text().splitlines()
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            key = (int(rec["episode"]), int(rec["env_index"]))
            rec["step"], rec["delta_upper_bound"], rec["threshold"] = (
                int(rec["step"]), float(rec["delta_upper_bound"]), float(rec["threshold"]),
            )  # fmt: skip
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}:{n} is not a bgr telemetry record ({type(e).__name__}: {e})") from None
        if rec.get("triggered"):
            raise ValueError(
                f"{path}: episode {key[0]} env {key[1]} triggered at step {rec['step']}: the run cut attempts, so it "
                "is not a shadow run; record one with --policy.judge=never"
            )
        groups[key].append(rec)
    if not groups:
        raise ValueError(f"{path} holds no telemetry records")
    if envs := sorted({env for _, env in groups} - {0}):
        raise ValueError(
            f"{path} holds envs {[0, *envs]} of one rollout: a batched rollout keeps stepping an env after its "
            "episode ended, and the log cannot tell where that was; run the shadow with --eval.batch_size=1"
        )
    episodes = []
    for (episode, _), recs in sorted(groups.items()):
        steps = [r["step"] for r in recs]
        if steps != list(range(len(steps))):
            raise ValueError(
                f"{path}: episode {episode} holds steps {steps[:5]}...: not one run's log (was the file appended "
                "to by two runs? --policy.telemetry_path appends)"
            )
        episodes.append(recs)
    if [e for e, _ in sorted(groups)] != list(range(len(episodes))):
        raise ValueError(f"{path}: episodes {sorted(e for e, _ in groups)} are not 0..{len(episodes) - 1}")
    return episodes


def successful_episodes(spec: str, n: int) -> list[int]:
    """``--successful-episodes``: ``all``, indices and ranges (``0,2,5-9``), or a ``lerobot-eval`` ``eval_info.json``
    (its ``per_episode`` successes); every index must be one of the log's ``n`` episodes."""
    if Path(spec).suffix == ".json":
        info = json.loads(Path(spec).read_text())
        rows = info.get("per_episode") or next(
            (v["per_episode"] for v in info.values() if isinstance(v, dict) and "per_episode" in v), None
        )
        if rows is None:
            raise ValueError(f"{spec} has no per_episode list (expected lerobot-eval's eval_info.json)")
        if len(rows) != n:
            raise ValueError(f"{spec} holds {len(rows)} episodes, the shadow log {n}: not the same run")
        return [int(r["episode_ix"]) for r in rows if r["success"]]
    if spec.strip().lower() == "all":
        return list(range(n))
    out = []
    for part in filter(None, (p.strip() for p in spec.split(","))):
        lo, dash, hi = part.partition("-")
        try:
            out += list(range(int(lo), int(hi) + 1)) if dash else [int(lo)]
        except ValueError:
            raise ValueError(f"--successful-episodes: {part!r} is not an index or a range a-b") from None
    if bad := sorted(i for i in out if not 0 <= i < n):
        raise ValueError(f"--successful-episodes: {bad} not among the shadow log's episodes 0..{n - 1}")
    return sorted(set(out))


def shadow_scores(
    episodes: list[list[dict]], k: int, rate: float, judge: str = "always", obstruction_lag: float | None = None
) -> list[float]:
    """Each episode's :func:`~lerobot_bgr.calibration.min_progress_ratio` from its logged upper bounds, over the
    steps the ``judge`` rule lets the monitor trigger at (from the logged grasp and lag signals)."""
    scores = []
    for recs in episodes:
        ub = torch.tensor([r["delta_upper_bound"] for r in recs], dtype=torch.float64)
        grasped = torch.tensor([bool(r.get("grasped", False)) for r in recs])
        lag = torch.tensor([float(r.get("attempt_lag", 0.0)) for r in recs])
        mask = judge_mask(judge, grasped, lag, obstruction_lag)
        keep = ~torch.isnan(ub) & (torch.ones_like(grasped) if mask is None else mask)
        scores.append(float(ub[keep].min()) / (k * rate) if keep.any() else math.inf)
    return scores


def calibrate_from_shadow(
    policy_path: str,
    log: Path,
    successes: str,
    out: Path,
    *,
    quantile: float = 0.0,
    margin: float = 0.9,
    target_false_trigger_rate: float | None = DEFAULT_FALSE_TRIGGER_RATE,
    confidence: float | None = None,
    judge: str = "always",
    obstruction_lag: float | None = None,
) -> dict:
    """Pick ``progress_ratio`` for the bgr checkpoint ``policy_path`` from the shadow run it logged to ``log`` and
    write the calibration record to ``out``; the log's thresholds must be this checkpoint's monitor's."""
    from lerobot_bgr_tools.calibrate import rule_record
    from lerobot_bgr_tools.calibration_report import write_record
    from lerobot_policy_bgr.bgr.modeling_bgr import BGRPolicy

    policy = BGRPolicy.from_pretrained(policy_path)
    monitor = policy.monitor_kwargs()
    k, n_std, rate = monitor["k"], monitor["n_std"], monitor["expected_progress_per_step"]
    if rate is None:
        raise ValueError("the checkpoint's value head records no demo length: set --policy.expected_progress_per_step")
    lag = obstruction_lag if obstruction_lag is not None else policy.config.action_space.obstruction_lag
    episodes = read_shadow_log(log)
    own = monitor["progress_ratio"] * k * rate  # the threshold this checkpoint's monitor tests against
    thresholds = {r["threshold"] for recs in episodes for r in recs}
    if bad := sorted(t for t in thresholds if not math.isclose(t, own, rel_tol=1e-5)):
        raise ValueError(
            f"{log}: thresholds {bad[:3]} where {policy_path}'s monitor tests against {own:.6g} (progress_ratio "
            f"{monitor['progress_ratio']:.4g} x k {k} x rate {rate:.4g}): the log was not written by this checkpoint's "
            "monitor; pass the checkpoint the shadow ran, with the --policy.k / --policy.progress_ratio it ran with"
        )
    won = successful_episodes(successes, len(episodes))
    scores = shadow_scores([episodes[i] for i in won], k, rate, judge, lag)
    record = {
        "policy": str(policy_path),
        "shadow_log": str(log),
        "episodes": len(episodes),
        "successful_episodes": won,
        "base_success": len(won) / len(episodes),
        "shadow_progress_ratio": monitor["progress_ratio"],
        "k": k,
        "n_std": n_std,
        "expected_progress_per_step": rate,
        "judge": judge,
        "obstruction_lag": lag,
        "grasp_threshold": policy.config.action_space.grasp_threshold,
        "seeds": list(range(len(episodes))),  # the rollouts tried, as the other calibrations' records count them
    }
    record |= rule_record(scores, target_rate=target_false_trigger_rate, quantile=quantile, margin=margin,
                          confidence=confidence)  # fmt: skip
    return write_record(record, out)
