"""What scoring every s-th step (``--policy.value_stride``) costs in detection: delay and false triggers.

    OMP_NUM_THREADS=1 python benchmarks/value_stride_delay.py --env bgr_so101 --base <diffusion ckpt> \\
        --value <bgr_value ckpt> --episodes 32 --out benchmarks/results/value_stride

Rolls the base policy out (``mode=base``: it never recovers, so one trace per episode shows the whole failing
attempt) with the value head recorded at every step, on ``train`` (held-out start states; the base's successes
there are the attempts a monitor must spare) and on ``test`` (the hidden perturbation: the env flags the step
an attempt starts failing, ``first_failure_step``). Then it replays the progress monitor of the bgr config the
task uses (k, n_std, progress_ratio 1 and the value head's rate) on the *same* traces at each stride, scoring
each of the s phases (steps p, p + s, p + 2s, ...) and averaging over them, and reports per stride:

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

from lerobot_bgr.calibration import first_trigger
from lerobot_bgr_tools.benchmark_presets import TASKS
from lerobot_bgr_tools.evaluate import evaluate
from lerobot_bgr_tools.factory import make_bgr_policy, make_env_fn


def record(args) -> tuple[dict, dict]:
    """Base-mode rollouts on train and test with the value head read every step: per variant the episodes'
    (success, first flagged failure step, value trace), and the monitor settings bgr uses on this task."""
    runs = {}
    for variant in ("train", "test"):
        policy, pre, post = make_bgr_policy(args.env, variant, args.base, args.value, "base", {"record_values": True})
        traces: list = []
        torch.manual_seed(0)
        outcomes = evaluate(
            policy, pre, post, make_env_fn(args.env, variant), list(range(args.seed, args.seed + args.episodes)),
            horizon=TASKS[args.env].horizon, batch_size=8, desc=f"{args.env}/{variant} base", value_traces=traces,
        )  # fmt: skip
        runs[variant] = [(o.success, o.first_failure_step, t) for o, t in zip(outcomes, traces, strict=True)]
        monitor = {k: v for k, v in policy.monitor_kwargs().items() if k not in ("stride", "progress_ratio")}
    return runs, monitor


def replay(runs: dict, monitor: dict, s: int) -> dict:
    """Detection on test and false triggers on train successes for a monitor scoring every ``s``-th step,
    averaged over the ``s`` phases a scored step can have (where the failure starts between two scored steps is
    chance: an env's phase is its index when staggered, the shared clock's when aligned)."""
    successes = [t for ok, _, t in runs["train"] if ok]
    false = [np.mean([first_trigger(t, monitor, stride=s, phase=p) is not None for p in range(s)]) for t in successes]
    failing = [(f, t) for _, f, t in runs["test"] if f is not None]
    delays, detected = [], 0.0
    for onset, t in failing:
        hits = [first_trigger(t, monitor, stride=s, start=onset, phase=p) for p in range(s)]
        delays += [h - onset for h in hits if h is not None]
        detected += np.mean([h is not None for h in hits])
    return {
        "stride": s,
        "train_successes": len(false),
        "false_trigger_rate": float(np.mean(false)) if false else None,
        "test_failing_attempts": len(failing),
        "detected": float(detected),
        "delay_mean": float(np.mean(delays)) if delays else None,
        "delay_median": float(np.median(delays)) if delays else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="bgr_so101", choices=sorted(TASKS))
    ap.add_argument("--base", type=Path, required=True)
    ap.add_argument("--value", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=32, help="per variant")
    ap.add_argument("--seed", type=int, default=5000, help="first start state (away from the benchmark's)")
    ap.add_argument("--strides", type=int, nargs="+", default=None, help="default: every divisor of k")
    ap.add_argument(
        "--progress-ratios", type=float, nargs="+", default=[1.0],
        help="threshold scales to replay (the paper: 1; the benchmark's calibrated ratio for the task)",
    )  # fmt: skip
    ap.add_argument("--traces", type=Path, default=None, help="replay the traces file of an earlier run")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    if args.traces is not None:
        saved = torch.load(args.traces)
        runs, monitor = saved["runs"], saved["monitor"]
    else:
        runs, monitor = record(args)
        if args.out is not None:
            args.out.mkdir(parents=True, exist_ok=True)
            torch.save({"runs": runs, "monitor": monitor}, args.out / f"{args.env}_traces.pt")
    k = monitor["k"]
    strides = args.strides or [s for s in range(1, k + 1) if k % s == 0]
    rows = [replay(runs, monitor | {"progress_ratio": r}, s) | {"progress_ratio": r}
            for r in args.progress_ratios for s in strides]  # fmt: skip
    took = time.time() - t0
    print(f"{args.env}: {monitor}, {args.episodes} episodes per variant ({took:.0f} s)")
    print("| progress_ratio | value_stride | false triggers on train successes | failing test attempts detected | "
          "delay mean | delay median | delay × stride 1 |\n|---|---|---|---|---|---|---|")  # fmt: skip
    for r in rows:
        ref = next(x for x in rows if x["progress_ratio"] == r["progress_ratio"] and x["stride"] == strides[0])
        ratio = r["delay_mean"] / ref["delay_mean"] if r["delay_mean"] and ref["delay_mean"] else float("nan")
        ftr = "–" if r["false_trigger_rate"] is None else f"{r['false_trigger_rate']:.2f}"
        mean, median = (float("nan") if r[key] is None else r[key] for key in ("delay_mean", "delay_median"))
        found = f"{r['detected']:.1f}/{r['test_failing_attempts']}"
        print(f"| {r['progress_ratio']:.3f} | {r['stride']} | {ftr} ({r['train_successes']} successes) | "
              f"{found} | {mean:.1f} | {median:.1f} | {ratio:.2f}× |")  # fmt: skip
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        out = {"env": args.env, "monitor": monitor, "episodes": args.episodes, "seed": args.seed,
               "base": str(args.base), "value": str(args.value), "seconds": took, "rows": rows}  # fmt: skip
        (args.out / f"{args.env}.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
