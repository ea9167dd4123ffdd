"""Where do BGR's retries start? Each attempt's first state against the episode's start, and what follows.

    OMP_NUM_THREADS=1 python benchmarks/retry_start.py --bench outputs/strong_peers --preset strong_peers_40k \\
        --env bgr_so101 --variant test --first-seed 100000 --episodes 16 --progress-ratio 0.390 \\
        --posture-dims 3 4 5 6 7 --out benchmarks/results/strong_peers/retry_start_so101.json

Algorithm 1 retries from where its recovery ends ("home"), and the base's demos all start at the env's reset
state. Where the recovery can only reach home in the action space's coordinates (an end-effector point) and the
state also holds what that does not fix (the joint posture of an arm with a free direction at that point), a
retry starts from a state no demo starts from. This study runs ``bgr`` (or ``bgr_no_skew``) on development start
states with the benchmark's models and, for every attempt (the first, from the reset, and each retry, from the
step after a recovery ended), reports:

* how far the attempt's first state is from the episode's reset state in ``--posture-dims`` (largest absolute
  difference; on SO-101 the five joint positions, radians);
* the value head's expected progress at the attempt's first step, and its rise over the next ``--look`` steps;
* how far the action space's point moved in those steps;
* with ``--world-dims`` (``environment_state`` dims, e.g. the block's position): how far the world is from the
  episode's reset at the attempt's first step (a failed attempt may have moved the object);
* whether the monitor cut the attempt, whether before the attempt had commanded a grasp, and after how many steps.

First attempts and retries are summarised apart: a retry that starts outside the demos moves and progresses
differently from a first attempt, and the monitor reads that as a failure.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from lerobot_bgr.telemetry import StepRecord


def attempt_rows(
    records: list[StepRecord],
    states: np.ndarray,
    posture_dims: list[int],
    position_dims: list[int],
    look: int,
    world: np.ndarray | None = None,
) -> list[dict]:
    """One row per attempt of one episode: ``records`` its step records (step 0 on), ``states`` ``[steps, S]``
    the states acted on, ``world`` (optional, ``[steps, W]``) the world dims to compare with the reset. An attempt
    starts at step 0 and at the step after each recovery ended; one with fewer than ``look`` steps of its own
    (before its trigger or the episode's end) is reported without its rise."""
    if len(records) != len(states) or (world is not None and len(world) != len(states)):
        raise ValueError(f"{len(records)} step records against {len(states)} states: not one episode")
    starts = [0] + [t + 1 for t, r in enumerate(records) if r.recovery_outcome and t + 1 < len(records)]
    rows = []
    for i, t0 in enumerate(starts):
        end = starts[i + 1] if i + 1 < len(starts) else len(records)
        trig = [t for t in range(t0, end) if records[t].triggered]
        last = trig[0] if trig else end - 1  # the attempt's last step of its own (a trigger starts the recovery)
        row = {
            "attempt": i,
            "start_step": t0,
            "posture_offset": float(np.abs(states[t0, posture_dims] - states[0, posture_dims]).max()),
            "value_at_start": records[t0].value_mean,
            "cut": bool(trig),
            "cut_before_grasp": bool(trig) and not records[trig[0]].grasped,
            "steps": last - t0 + 1,
        }
        if world is not None:
            row["world_moved"] = float(np.linalg.norm(world[t0] - world[0]))
        if t0 + look <= last:
            row["value_rise"] = records[t0 + look].value_mean - records[t0].value_mean
            row["moved"] = float(np.linalg.norm(states[t0 + look, position_dims] - states[t0, position_dims]))
        rows.append(row)
    return rows


def summarise(rows: list[dict]) -> dict:
    """First attempts and retries apart: counts, means and medians of each row field."""
    out = {}
    for name, group in (
        ("first", [r for r in rows if r["attempt"] == 0]),
        ("retry", [r for r in rows if r["attempt"]]),
    ):
        if not group:
            continue
        s = {"attempts": len(group), **{key: sum(r[key] for r in group) for key in ("cut", "cut_before_grasp")}}
        for key in ("posture_offset", "value_at_start", "value_rise", "moved", "world_moved", "steps"):
            vals = [r[key] for r in group if key in r]
            if vals:
                s[key] = {"mean": float(np.mean(vals)), "median": float(np.median(vals)), "n": len(vals)}
        out[name] = s
    return out


def run(args: argparse.Namespace) -> dict:
    import torch

    from lerobot_bgr_tools.benchmark_presets import PRESETS
    from lerobot_bgr_tools.evaluate import evaluate
    from lerobot_bgr_tools.factory import make_bgr_policy, make_env_fn

    torch.set_num_threads(1)
    preset = PRESETS[args.preset]
    models = args.bench / "models" / args.env / f"seed{args.model_seed}"
    base = models / "base" / "checkpoints" / "last" / "pretrained_model"
    value = models / "value" / "checkpoints" / "last" / "pretrained_model"
    obs = {"obs_type": preset.obs_type, "image_size": preset.image_size}
    policy, pre, post = make_bgr_policy(
        args.env, args.variant, base, value, args.method, preset.bgr_args,
        {"progress_ratio": args.progress_ratio}, **obs,
    )  # fmt: skip
    k = policy.config.k
    position_dims = list(policy.build_action_space().state_position)  # the moved point's state dims
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    rows, successes = [], 0
    for start in range(0, len(seeds), preset.batch_size):  # one batch per call: policy.telemetry is its records
        batch, frames = seeds[start : start + preset.batch_size], []
        outcomes = evaluate(
            policy, pre, post, make_env_fn(args.env, args.variant, **obs, **preset.env_options_of(args.env)), batch,
            horizon=preset.horizon_of(args.env),
            batch_size=len(batch), common_noise=True, episode_frames=frames, desc=f"{args.env}/{args.variant}",
        )  # fmt: skip
        records = policy.telemetry
        for e, (seed, episode, outcome) in enumerate(zip(batch, frames, outcomes, strict=True)):
            states = np.stack([np.asarray(f["observation.state"], np.float64) for f in episode])
            world = None
            if args.world_dims:
                env = np.stack([np.asarray(f["observation.environment_state"], np.float64) for f in episode])
                world = env[:, args.world_dims]
            mine = [r for r in records if r.env_index == e][: len(states)]
            for row in attempt_rows(mine, states, args.posture_dims, position_dims, args.look, world):
                rows.append({"seed": seed, "success": outcome.success, **row})
            successes += outcome.success
    return {
        "command": "python benchmarks/retry_start.py " + " ".join(args.argv),
        "env": args.env, "variant": args.variant, "method": args.method, "seeds": [seeds[0], seeds[-1]],
        "progress_ratio": args.progress_ratio, "k": k, "look": args.look, "posture_dims": args.posture_dims,
        "world_dims": args.world_dims,
        "success": successes / len(seeds), "summary": summarise(rows), "attempts": rows,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    import sys

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bench", type=Path, required=True, help="a benchmark output directory (its models/)")
    p.add_argument("--preset", required=True, help="the preset the models were trained with")
    p.add_argument("--env", required=True)
    p.add_argument("--variant", default="test")
    p.add_argument("--method", choices=("bgr", "bgr_no_skew"), default="bgr")
    p.add_argument("--model-seed", type=int, default=0)
    p.add_argument("--progress-ratio", type=float, required=True, help="the calibrated ratio (results.json's)")
    p.add_argument("--first-seed", type=int, default=100_000, help="development start states, not a held-out block")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--posture-dims", type=int, nargs="+", required=True, help="state dims the recovery does not fix")
    p.add_argument(
        "--world-dims",
        type=int,
        nargs="*",
        default=[],
        help="environment_state dims to compare with the reset (e.g. the block's position: 0 1 2)",
    )
    p.add_argument("--look", type=int, default=10, help="policy steps after an attempt's start to measure over")
    p.add_argument("--out", type=Path, default=None)
    argv = sys.argv[1:] if argv is None else argv
    args = p.parse_args(argv)
    args.argv = argv
    t0 = time.time()
    report = run(args)
    report["seconds"] = round(time.time() - t0, 1)
    for name, s in report["summary"].items():
        parts = [f"{name}: {s['attempts']} attempts, {s['cut']} cut, {s['cut_before_grasp']} of them before a grasp"]
        for key in ("posture_offset", "value_at_start", "value_rise", "moved", "world_moved", "steps"):
            if key in s:
                parts.append(f"{key} mean {s[key]['mean']:.3f} (median {s[key]['median']:.3f})")
        print("; ".join(parts))
    print(f"success {report['success']:.2f} of {args.episodes}; {report['seconds']} s")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")
