"""Which monitor settings spare the base's successes, and what they cost in detection: replayed on recorded traces.

    OMP_NUM_THREADS=1 python benchmarks/monitor_replay.py --traces <dir>/bgr_caddy_traces.pt \\
        --k 10 20 40 --n-std 2 3 4 --targets 0.2 0.35 --out benchmarks/results/monitor_replay/bgr_caddy.json

The traces are those ``benchmarks/value_stride_delay.py --out`` saves: base-policy rollouts on ``train`` (the
successes a monitor must spare) and ``test`` (the env flags where an attempt starts failing), with the value
head read every step. For each ``k`` and ``n_std`` the successful ``train`` traces are split in two by start
state (even / odd position): the calibration half sets ``progress_ratio`` by the split-conformal rule
(:func:`lerobot_bgr.calibration.conformal_progress_ratio`) for each target false-trigger rate, and the held-out
half measures it. Reported per setting and target:

* ``ratio``: the calibrated ``progress_ratio``, or why none exists (too many successes lose progress with
  confidence: score <= 0, which no ratio spares);
* false triggers: the share of held-out successes the monitor would cut (the guarantee bounds its expectation);
* detection on ``test``: failing attempts caught after their flagged onset, and the mean delay;
* the paper's ``progress_ratio = 1`` on the same traces, for reference.

A score below 0 means V fell by more than ``n_std`` standard deviations of the delta over ``k`` steps while the
attempt went on to succeed: no threshold on the ratio can spare it, only the score (``k``, ``n_std``, the value
head) can.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from lerobot_bgr.calibration import conformal_progress_ratio, first_trigger, min_progress_ratio


def detection(failing: list, monitor: dict) -> tuple[int, float | None]:
    delays = []
    for onset, t in failing:
        hit = first_trigger(t, monitor, start=onset)
        if hit is not None:
            delays.append(hit - onset)
    return len(delays), (float(np.mean(delays)) if delays else None)


def evaluate_setting(runs: dict, base: dict, k: int, n_std: float, targets: list[float]) -> list[dict]:
    successes = [t for ok, _, t in runs["train"] if ok]
    cal, held = successes[0::2], successes[1::2]
    failing = [(f, t) for _, f, t in runs["test"] if f is not None]
    rate = base["expected_progress_per_step"]
    scores = [min_progress_ratio(t, k, n_std, rate) for t in successes]
    monitor = base | {"k": k, "n_std": n_std}
    rows = []
    for target in [None, *targets]:
        row = {"k": k, "n_std": n_std, "target": target, "successes_scored_below_0": int(sum(s <= 0 for s in scores))}
        if target is None:
            ratio = 1.0  # the paper's
        else:
            try:
                ratio = conformal_progress_ratio(
                    cal, k=k, n_std=n_std, expected_progress_per_step=rate, target_false_trigger_rate=target
                ).progress_ratio
            except ValueError as e:
                rows.append(row | {"ratio": None, "reason": str(e)})
                continue
        m = monitor | {"progress_ratio": ratio}
        found, delay = detection(failing, m)
        cut = [first_trigger(t, m) is not None for t in held]
        rows.append(row | {"ratio": ratio, "held_out_successes": len(held), "false_trigger_rate": float(np.mean(cut)),
                           "failing": len(failing), "detected": found, "delay_mean": delay})  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--traces", type=Path, required=True, help="a *_traces.pt of benchmarks/value_stride_delay.py")
    ap.add_argument("--k", type=int, nargs="+", default=[10, 20, 40])
    ap.add_argument("--n-std", type=float, nargs="+", default=[2.0, 3.0, 4.0])
    ap.add_argument("--targets", type=float, nargs="+", default=[0.2, 0.35])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    saved = torch.load(args.traces)
    runs, base = saved["runs"], saved["monitor"]
    n_ok = sum(ok for ok, _, _ in runs["train"])
    n_fail = sum(f is not None for _, f, _ in runs["test"])
    print(f"{args.traces.name}: {n_ok}/{len(runs['train'])} train successes (half calibrate, half held out), "
          f"{n_fail}/{len(runs['test'])} flagged failing test attempts; monitor {base}")  # fmt: skip
    print("| k | n_std | successes scored < 0 | target | progress_ratio | held-out false triggers | failing detected | "
          "delay mean |\n|---|---|---|---|---|---|---|---|")  # fmt: skip
    rows = []
    for k in args.k:
        for n_std in args.n_std:
            for r in evaluate_setting(runs, base, k, n_std, args.targets):
                rows.append(r)
                tgt = "paper (1.0)" if r["target"] is None else f"{r['target']:.2f}"
                if r["ratio"] is None:
                    print(f"| {k} | {n_std:g} | {r['successes_scored_below_0']}/{n_ok} | {tgt} | none | – | – | – |")
                    continue
                delay = "–" if r["delay_mean"] is None else f"{r['delay_mean']:.1f}"
                cut = f"{r['false_trigger_rate']:.2f} (of {r['held_out_successes']})"
                print(f"| {k} | {n_std:g} | {r['successes_scored_below_0']}/{n_ok} | {tgt} | {r['ratio']:.3f} | "
                      f"{cut} | {r['detected']}/{r['failing']} | {delay} |")  # fmt: skip
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        cmd = "OMP_NUM_THREADS=1 python benchmarks/monitor_replay.py " + " ".join(sys.argv[1:])
        args.out.write_text(json.dumps({"command": cmd, "monitor": base, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
