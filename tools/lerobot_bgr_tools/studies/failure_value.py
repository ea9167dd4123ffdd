"""Does a failure-aware value head (``--policy.learn_from_failures``) catch failures sooner, sparing successes?

    lerobot-bgr record-rollouts --env bgr_caddy --variant train --seed 5000 --episodes 32 --out <dir>/train ...
    lerobot-bgr record-rollouts --env bgr_caddy --variant test --seed 5000 --episodes 32 --out <dir>/test ...
    OMP_NUM_THREADS=1 python benchmarks/failure_value.py --env bgr_caddy --train <dir>/train --test <dir>/test \\
        --values paper=<bgr_value ckpt> aware=<failure-aware ckpt> --out benchmarks/results/failure_value

Every head scores the *same* recorded base rollouts (held-out start states, never in any head's training set), and
the bgr monitor of the task (k, n_std, progress_ratio 1) is replayed on each head's value trace:

* false triggers: the share of the base's successful ``train`` rollouts with a trigger before their success (an
  attempt that was going to succeed, cut);
* detection on ``test``: of the rollouts whose attempt the env flags as failing (``first_failure_step``), the share
  caught before the episode ends, and the steps from the flagged onset to the trigger; paired per rollout against the
  first head (sign test on who catches it sooner, a miss counting as the slowest);
* the value read after the failure: mean expected progress over each failing rollout's frames from its onset on.

Each head runs with its own demo rate (``expected_progress_per_step`` = 1 / its mean successful-episode length) and,
in a second row, with the first head's rate, so a change of rate (a head that also learned from the base's slower
successes counts a slower pace) is told apart from a change of the values.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_bgr.calibration import first_trigger
from lerobot_bgr.progress import bin_centers
from lerobot_bgr_tools.benchmark_presets import TASKS
from lerobot_bgr_tools.benchmark_stats import sign_test
from lerobot_bgr_tools.rollouts import load_rollouts, rollout_traces


def score(train: tuple[list, dict], test: tuple[list, dict], monitor: dict) -> dict:
    """False triggers on train successes, detection on flagged test failures, value after the failure."""
    (tr, tr_out), (te, te_out) = train, test
    successes = [t for t, ok in zip(tr, tr_out["success"], strict=True) if ok]
    false = [first_trigger(t, monitor) is not None for t in successes]
    centers = bin_centers(te[0].shape[-1], torch.float64)
    delays, after = [], []
    for t, onset in zip(te, te_out["first_failure_step"], strict=True):
        if onset is None:
            continue
        hit = first_trigger(t, monitor, start=onset)
        delays.append(None if hit is None else hit - onset)
        after.append(float((t[onset:] @ centers).mean()))
    found = [d for d in delays if d is not None]
    return {
        "train_successes": len(successes),
        "false_trigger_rate": float(np.mean(false)) if false else None,
        "test_failing": len(delays),
        "detected": len(found),
        "delay_mean": float(np.mean(found)) if found else None,
        "delay_median": float(np.median(found)) if found else None,
        "value_after_failure": float(np.mean(after)) if after else None,
        "delays": delays,
        "cut": false,  # per train success, in episode order: did the monitor fire (pairs settings per rollout)
    }


def paired(a: list, b: list, horizon: int) -> dict:
    """Per failing rollout, who catches it sooner (a miss counts as ``horizon``)."""
    da = [horizon if d is None else d for d in a]
    db = [horizon if d is None else d for d in b]
    wins = sum(y < x for x, y in zip(da, db, strict=True))
    losses = sum(y > x for x, y in zip(da, db, strict=True))
    return {"sooner": wins, "later": losses, "ties": len(da) - wins - losses, "p_sign": sign_test(wins, losses)}


def task_k(env: str) -> int:
    """The look-back bgr uses on ``env``: its geometry's ``k``, else BGRConfig's default."""
    from lerobot_bgr_envs.entry_points import load_object
    from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig

    default = next(f.default for f in dataclasses.fields(BGRConfig) if f.name == "k")
    return int(load_object(TASKS[env].geometry).get("k", default))


def save_traces(path: Path, train: tuple[list, dict], test: tuple[list, dict], rate: float, k: int) -> None:
    """One head's traces as ``benchmarks/value_stride_delay.py --out`` saves them: per variant (success, flagged
    onset, ``[T, B]`` trace), and the monitor's settings."""
    runs = {
        split: [(ok, onset, t) for t, ok, onset in zip(tr, out["success"], out["first_failure_step"], strict=True)]
        for split, (tr, out) in (("train", train), ("test", test))
    }
    monitor = {"expected_progress_per_step": rate, "k": k, "n_std": 2.0, "num_bins": train[0][0].shape[-1]}
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"runs": runs, "monitor": monitor}, path)


def plot(rows: list[dict], path: Path) -> Path:
    """False-trigger rate (x) against the share of failing test attempts caught (y), one line per head over its
    monitor settings (own rate): a head whose line lies up and to the left spares more and catches more."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    for name in dict.fromkeys(r["value"] for r in rows):
        own = sorted(
            (r for r in rows if r["value"] == name and r["rate_of"] == name), key=lambda r: r["false_trigger_rate"]
        )
        xs = [r["false_trigger_rate"] for r in own]
        ys = [r["detected"] / max(r["test_failing"], 1) for r in own]
        ax.plot(xs, ys, "o-", label=name)
        for r, x, y in zip(own, xs, ys, strict=True):
            ax.annotate(f"{r['n_std']:g}σ×{r['progress_ratio']:g}", (x, y), fontsize=6, alpha=0.7)
    ax.set_xlabel("false triggers: share of successful train rollouts cut")
    ax.set_ylabel("failing test attempts caught")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="bgr_caddy", choices=sorted(TASKS))
    ap.add_argument("--train", type=Path, required=True, help="record-rollouts output on the train variant")
    ap.add_argument("--test", type=Path, required=True, help="record-rollouts output on the test variant")
    ap.add_argument("--values", nargs="+", required=True, help="name=bgr_value checkpoint; the first is the reference")
    ap.add_argument("--k", type=int, default=None, help="monitor look-back (default: the task's bgr setting)")
    ap.add_argument("--n-std", type=float, nargs="+", default=[2.0], help="upper-bound widths to replay (paper: 2)")
    ap.add_argument("--progress-ratios", type=float, nargs="+", default=[1.0], help="threshold scales (paper: 1)")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--save-traces", type=Path, default=None,
        help="write each head's traces as <name>_traces.pt in value_stride_delay.py's format (for monitor_replay.py)",
    )  # fmt: skip
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    k = args.k or task_k(args.env)
    heads = dict(v.split("=", 1) for v in args.values)
    data = {split: load_rollouts(folder) for split, folder in (("train", args.train), ("test", args.test))}
    scored, ref = {}, None
    for name, path in heads.items():
        tr, rate = rollout_traces(Path(path), data["train"][0])
        te, _ = rollout_traces(Path(path), data["test"][0])
        scored[name] = (tr, te, rate)
        ref = ref or (name, rate)
        if args.save_traces is not None:
            save_traces(args.save_traces / f"{name}_traces.pt", (tr, data["train"][1]), (te, data["test"][1]), rate, k)
    rows = []
    for n_std in args.n_std:
        for ratio in args.progress_ratios:
            setting = []
            for name, (tr, te, rate) in scored.items():
                for rate_of, r in ((name, rate), ref) if name != ref[0] else ((name, rate),):
                    monitor = {"expected_progress_per_step": r, "k": k, "n_std": n_std, "progress_ratio": ratio,
                               "num_bins": tr[0].shape[-1]}  # fmt: skip
                    row = {"value": name, "rate_of": rate_of, "expected_progress_per_step": r, "n_std": n_std,
                           "progress_ratio": ratio}  # fmt: skip
                    setting.append(row | score((tr, data["train"][1]), (te, data["test"][1]), monitor))
            for row in setting:  # paired with the first head at the same setting
                row["vs_first"] = paired(setting[0]["delays"], row["delays"], TASKS[args.env].horizon)
            rows += setting
    took = time.time() - t0
    print(f"{args.env}: k={k}, {data['train'][0].meta.total_episodes} train / "
          f"{data['test'][0].meta.total_episodes} test rollouts ({took:.0f} s)")  # fmt: skip
    print("| value head | rate of | n_std | progress_ratio | false triggers on train successes | failing test attempts "
          "caught | delay mean | delay median | V after the failure | sooner / later than the first (p) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        v = r["vs_first"]
        mean, median = (float("nan") if r[key] is None else r[key] for key in ("delay_mean", "delay_median"))
        print(f"| {r['value']} | {r['rate_of']} | {r['n_std']:g} | {r['progress_ratio']:g} | "
              f"{r['false_trigger_rate']:.2f} ({r['train_successes']}) | {r['detected']}/{r['test_failing']} | "
              f"{mean:.1f} | {median:.1f} | {r['value_after_failure']:.2f} | "
              f"{v['sooner']} / {v['later']} (p = {v['p_sign']:.3f}) |")  # fmt: skip
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        out = {"env": args.env, "k": k, "values": heads, "train": str(args.train), "test": str(args.test),
               "seconds": took, "rows": rows}  # fmt: skip
        (args.out / f"{args.env}.json").write_text(json.dumps(out, indent=1))
        if len(args.n_std) * len(args.progress_ratios) > 1:
            print(f"wrote {plot(rows, args.out / f'{args.env}_tradeoff.png')}")


if __name__ == "__main__":
    main()
