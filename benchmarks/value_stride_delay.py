"""What scoring every s-th step (``--policy.value_stride``) costs in detection: delay and false triggers.

    OMP_NUM_THREADS=1 python benchmarks/value_stride_delay.py --env bgr_so101 --base <diffusion ckpt> \\
        --value <bgr_value ckpt> --episodes 32 --out benchmarks/results/value_stride

Rolls the base policy out (``mode=base``: it never recovers, so one trace per episode shows the whole failing
attempt) with the value head recorded at every step, on ``train`` (held-out start states; the base's successes
there are the attempts a monitor must spare) and on ``test`` (the hidden perturbation: the env flags the step
an attempt starts failing, ``first_failure_step``). Then it replays the progress monitor of the bgr config the
task uses (k, n_std, progress_ratio 1 and the value head's rate) on the *same* traces at each stride, scoring
env phase 0 (steps 0, s, 2s, ...), and reports per stride:

* detection on ``test``: of the episodes whose attempt fails (flagged), the share the monitor catches before the
  episode ends, and the mean / median steps from the flagged start of the failure to the trigger;
* false triggers on ``train``: the share of the base's successful episodes with a trigger before success.

Matched by construction: every stride sees the same rollouts, so differences are the stride's alone.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_bgr import ProgressMonitor
from lerobot_policy_bgr.benchmark_presets import TASKS
from lerobot_policy_bgr.evaluate import evaluate
from lerobot_policy_bgr.factory import make_bgr_policy, make_env_fn


def first_trigger(trace: torch.Tensor, monitor: dict, stride: int, start: int = 0) -> int | None:
    """The first step >= ``start`` at which a monitor scoring every ``stride``-th step triggers on ``trace``."""
    m = ProgressMonitor(**(monitor | {"stride": stride}))
    for t in range(0, len(trace), stride):
        if m.update(trace[t][None].double())[0] and t >= start:
            return t
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="bgr_so101", choices=sorted(TASKS))
    ap.add_argument("--base", type=Path, required=True)
    ap.add_argument("--value", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=32, help="per variant")
    ap.add_argument("--seed", type=int, default=5000, help="first start state (away from the benchmark's)")
    ap.add_argument("--strides", type=int, nargs="+", default=None, help="default: every divisor of k")
    ap.add_argument("--progress-ratio", type=float, default=1.0, help="the threshold's scale (the paper: 1)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    horizon = TASKS[args.env].horizon
    runs = {}
    for variant in ("train", "test"):
        policy, pre, post = make_bgr_policy(
            args.env,
            variant,
            args.base,
            args.value,
            "base",
            {"record_values": True, "progress_ratio": args.progress_ratio},
        )
        traces: list = []
        torch.manual_seed(0)
        outcomes = evaluate(
            policy, pre, post, make_env_fn(args.env, variant), list(range(args.seed, args.seed + args.episodes)),
            horizon=horizon, batch_size=8, desc=f"{args.env}/{variant} base", value_traces=traces,
        )  # fmt: skip
        runs[variant] = (outcomes, traces)
        monitor = {k: v for k, v in policy.monitor_kwargs().items() if k != "stride"}
    k = monitor["k"]
    strides = args.strides or [s for s in range(1, k + 1) if k % s == 0]
    rows = []
    for s in strides:
        train_o, train_t = runs["train"]
        wins = [(o, t) for o, t in zip(train_o, train_t, strict=True) if o.success]
        false = [first_trigger(t, monitor, s) is not None for _, t in wins]
        test_o, test_t = runs["test"]
        failing = [(o, t) for o, t in zip(test_o, test_t, strict=True) if o.first_failure_step is not None]
        delays = []
        for o, t in failing:
            hit = first_trigger(t, monitor, s, start=o.first_failure_step)
            if hit is not None:
                delays.append(hit - o.first_failure_step)
        rows.append({
            "stride": s,
            "train_successes": len(wins),
            "false_trigger_rate": float(np.mean(false)) if false else None,
            "test_failing_attempts": len(failing),
            "detected": len(delays),
            "delay_mean": float(np.mean(delays)) if delays else None,
            "delay_median": float(np.median(delays)) if delays else None,
        })  # fmt: skip
    base = rows[0]
    print(
        f"{args.env}: k={k}, n_std={monitor['n_std']}, {args.episodes} episodes per variant ({time.time() - t0:.0f} s)"
    )
    print("| value_stride | false triggers on train successes | failing test attempts detected | delay mean | "
          "delay median | delay × stride 1 |\n|---|---|---|---|---|---|")  # fmt: skip
    for r in rows:
        ratio = r["delay_mean"] / base["delay_mean"] if r["delay_mean"] and base["delay_mean"] else float("nan")
        ftr = "–" if r["false_trigger_rate"] is None else f"{r['false_trigger_rate']:.2f}"
        mean, median = (float("nan") if r[key] is None else r[key] for key in ("delay_mean", "delay_median"))
        print(f"| {r['stride']} | {ftr} ({r['train_successes']} successes) | "
              f"{r['detected']}/{r['test_failing_attempts']} | {mean:.1f} | {median:.1f} | {ratio:.2f}× |")  # fmt: skip
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        record = {"env": args.env, "monitor": monitor, "episodes": args.episodes, "seed": args.seed,
                  "seconds": time.time() - t0, "rows": rows}  # fmt: skip
        (args.out / f"{args.env}.json").write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
