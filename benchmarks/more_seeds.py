"""The benchmark's methods on more matched start states than a preset's evaluation gives, pair by pair.

A preset's 16 episodes per cell cannot tell a few episodes apart (on the same `quick` models, changing only which
random draws the recovery methods got moved a CaddyGrasp-test cell by 5 of 16 episodes). This reuses a finished
benchmark's models and calibrated ``progress_ratio``, runs ``--methods`` on further start states, adds the
benchmark's own episodes of that variant, and compares every two methods pair by pair: the start states only one
of them solved, with an exact sign test on those, and the paper's diversity measure (Fig. exp2, right), the mean
horizontal distance between consecutive attempts.

    python benchmarks/more_seeds.py --bench /tmp/bq6/quick --env bgr_caddy --variant test \
        --episodes 48 --first-seed 100016 --out benchmarks/results/quick/more_seeds_bgr_caddy_test.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
from pathlib import Path

import numpy as np

from lerobot_bgr_tools.attempts import mean_attempt_gap
from lerobot_bgr_tools.benchmark_jobs import EvalJob, run_jobs
from lerobot_bgr_tools.benchmark_presets import METHODS, PRESETS
from lerobot_bgr_tools.benchmark_stats import matched_pairs, wilson
from lerobot_bgr_tools.benchmark_training import log_line, trained_checkpoints
from lerobot_bgr_tools.provenance import provenance


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bench", type=Path, required=True, help="a finished `lerobot-bgr benchmark` output directory")
    p.add_argument("--env", required=True, help="env type, e.g. bgr_caddy")
    p.add_argument("--variant", required=True)
    p.add_argument("--episodes", type=int, default=48, help="start states per method and model seed")
    p.add_argument("--first-seed", type=int, default=100_016, help="past the preset's own evaluation seeds")
    p.add_argument("--methods", default=",".join(METHODS), help="comma-separated, of " + ",".join(METHODS))
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--out", type=Path, default=None, help="write the comparison and every episode here (json)")
    p.add_argument(
        "--common-noise",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="each episode its own noise stream (default: as the benchmark run's own episodes were made, which its "
        "provenance records; off for runs made before it did)",
    )
    p.add_argument("--block", choices=("development", "held-out"), default="development",
                   help="what these start states are for, recorded in the output's provenance")  # fmt: skip
    args = p.parse_args()

    results_path = args.bench / "results.json"
    if not results_path.is_file():
        raise SystemExit(f"{results_path} is missing: --bench must be a finished benchmark output directory")
    bench = json.loads(results_path.read_text())
    preset = PRESETS[bench["preset"]]
    if args.env not in preset.tasks:
        raise SystemExit(f"preset {bench['preset']!r} has no {args.env!r}; it has {sorted(preset.tasks)}")
    methods = args.methods.split(",")
    if unknown := set(methods) - set(METHODS):
        raise SystemExit(f"unknown methods {sorted(unknown)}; choose from {METHODS}")
    calibration = bench.get("calibration", {}).get(args.env, {})
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    common = args.common_noise
    if common is None:  # the run's own episodes are joined to these: make them the same way
        common = bool(bench.get("provenance", {}).get("common_noise", False))
    key = f"{args.env}/{args.variant}"
    own = bench.get("episodes", {}).get(key, {})  # the benchmark's own start states, same models
    if overlap := sorted(set(seeds) & {e["seed"] for eps in own.values() for model in eps for e in model}):
        raise SystemExit(f"start states {overlap} are the benchmark's own; choose --first-seed past them")
    if own and (absent := [m for m in methods if m not in own]):
        raise SystemExit(f"the benchmark has no {absent} episodes on {key}")
    half = (len(seeds) + 1) // 2  # two jobs per method, so both workers share one method's episodes
    horizon = preset.horizon_of(args.env)
    jobs = []
    for model in preset.model_seeds:
        ckpts = trained_checkpoints(args.bench, args.env, model)
        if missing := [str(c) for c in ckpts if not c.is_dir()]:
            raise SystemExit(f"missing checkpoints: {missing}")
        ratio = calibration.get(str(model), {}).get("progress_ratio")
        for method in methods:
            over = {"progress_ratio": ratio} if method.startswith("bgr") and ratio is not None else {}
            for part, chunk in enumerate((seeds[:half], seeds[half:])):
                jobs.append(
                    EvalJob(args.env, args.variant, method, model, *ckpts, preset, chunk, horizon, over, part, common)
                )
    log_line(f"{args.env}/{args.variant}: {', '.join(methods)} on start states {seeds[0]}..{seeds[-1]}")
    done = run_jobs(jobs, args.workers)

    episodes = {  # [model seed][episode], as in results.json
        m: [
            own.get(m, [[]] * len(preset.model_seeds))[i]
            + [o.to_dict() for part in (0, 1) for o in done[(args.variant, m, model, part)][0]]
            for i, model in enumerate(preset.model_seeds)
        ]
        for m in methods
    }
    all_seeds = sorted({e["seed"] for e in episodes[methods[0]][0]})
    flat = {m: [e for model in episodes[m] for e in model] for m in methods}
    report: dict = {
        "bench": str(args.bench),
        "preset": bench["preset"],
        "env": key,
        "seeds": all_seeds,
        "new_seeds": seeds,
        "model_seeds": list(preset.model_seeds),
        "success": {m: float(np.mean([e["success"] for e in flat[m]])) for m in methods},
        "recoveries": {m: float(np.mean([e["recoveries"] for e in flat[m]])) for m in methods},
        "attempt_gap_m": {m: mean_attempt_gap(episodes[m])[0] for m in methods},
        "provenance": provenance(
            bench["preset"],
            vars(preset),
            args.first_seed,
            args.episodes,
            args.block,
            common_noise=common,
            joined_with=str(results_path),
        ),  # fmt: skip
    }
    report["pairs"] = {
        f"{a} vs {b}": matched_pairs(episodes[a], episodes[b]) for a, b in itertools.combinations(methods, 2)
    }
    for m in methods:
        spread = report["attempt_gap_m"][m]
        print(
            f"{m:>12}: success {report['success'][m]:.3f} ({len(flat[m])} episodes), recoveries "
            f"{report['recoveries'][m]:.2f}, consecutive attempts "
            + (f"{spread * 100:.1f} cm apart" if spread is not None else "none")
        )
    for name, pr in report["pairs"].items():
        a, b = name.split(" vs ")
        print(
            f"{name:>24}: only {a} {len(pr['only_a'])}, only {b} {len(pr['only_b'])}, both {pr['both']}, "
            f"neither {pr['neither']}; exact sign test p = {pr['sign_test_p']:.3f}"
        )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report | {"episodes": episodes}, indent=1))
        plot_success(report, {m: len(flat[m]) for m in methods}, args.out.with_suffix(".png"))
        print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


def plot_success(report: dict, n: dict[str, int], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lerobot_bgr_tools.benchmark_report import COLORS

    methods = list(report["success"])
    fig, ax = plt.subplots(figsize=(1.5 + 1.3 * len(methods), 3.4))
    for i, m in enumerate(methods):
        rate = report["success"][m]
        lo, hi = wilson(round(rate * n[m]), n[m])
        ax.bar(i, rate, color=COLORS[m], yerr=[[rate - lo], [hi - rate]], capsize=4)
        ax.text(i, 0.02, f"{rate:.2f}", ha="center", color="white", fontsize=9)
    ax.set_xticks(range(len(methods)), methods)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title(f"{report['env']}: {n[methods[0]]} matched start states per method (95 % Wilson)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
