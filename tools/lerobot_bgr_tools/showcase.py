"""``lerobot-bgr showcase``: the committed checkpoints on a real robosuite task, the paper's comparison in minutes.

README command 1 ends here. ``base``, ``bgr_no_skew`` and ``bgr`` on the same few start states of a fixed, named
block, every episode drawing its diffusion noise from its own stream seeded by its start state (common random
numbers: two methods act identically until BGR first triggers), so the paired counts say what BGR changed and
nothing else. It prints the per-method table and the start states only one method solved, and draws a figure:
which start states each method solved with how many recoveries, and one ``bgr`` episode's progress test (the
upper bound of ``V(s_t) - V(s_{t-k})`` against the expected progress, triggers and recoveries).

Eight start states decide nothing: the sign test is printed so that no one reads more into the table than it
holds; the benchmark (``lerobot-bgr benchmark``) is where claims are made.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from lerobot_bgr_tools.benchmark_jobs import EvalJob, run_jobs
from lerobot_bgr_tools.benchmark_presets import PRESETS
from lerobot_bgr_tools.benchmark_stats import matched_pairs
from lerobot_bgr_tools.benchmark_training import trained_checkpoints

METHODS = ("base", "bgr_no_skew", "bgr")
SHOWCASE_SEED = 900_000  # the showcase block: start states no tuning or reported evaluation uses


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--bench",
        type=Path,
        default=Path("benchmarks/checkpoints/strong"),
        help="a benchmark directory with models/<env>/seed<m>/ (default: the committed strong CaddyGrasp base)",
    )
    parser.add_argument(
        "--preset", default="strong_40k", choices=sorted(PRESETS), help="the preset they were trained with"
    )
    parser.add_argument("--env", default="bgr_caddy", help="env type (default: CaddyGrasp)")
    parser.add_argument("--variant", default="test", help="task variant (default: test, the hidden change)")
    parser.add_argument("--model-seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=8, help="start states (8: about 4 min on 2 cores)")
    parser.add_argument("--first-seed", type=int, default=SHOWCASE_SEED, help="first start state of the block")
    parser.add_argument(
        "--calibration",
        default=None,
        help="a `lerobot-bgr calibrate` record whose progress_ratio bgr uses (default: the one committed beside the "
        "checkpoints, <bench>/models/<env>/seed<m>/calibration.json, if there is one); `paper`: the paper's ratio 1",
    )
    parser.add_argument("--horizon", type=int, default=None, help="policy steps per episode (default: the task's)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("outputs/showcase"), help="results.json and showcase.png")


def showcase(
    bench: Path,
    preset_name: str,
    env: str,
    variant: str,
    seeds: list[int],
    model_seed: int = 0,
    progress_ratio: float | None = None,
    workers: int = 2,
    out: Path | None = None,
    horizon: int | None = None,
) -> dict:
    """The three methods on ``seeds`` with common noise; the report (and, given ``out``, its files)."""
    preset = PRESETS[preset_name]
    base, value = trained_checkpoints(bench, env, model_seed)
    if missing := [str(c) for c in (base, value) if not c.is_dir()]:
        raise SystemExit(f"missing checkpoints {missing}: is --bench a benchmark directory with models/?")
    over = {"progress_ratio": progress_ratio} if progress_ratio is not None else {}
    half = (len(seeds) + 1) // 2  # two jobs per method: six on two workers finish sooner than three
    jobs = [
        EvalJob(env, variant, m, model_seed, base, value, preset, part_seeds, horizon or preset.horizon_of(env),
                over if m.startswith("bgr") else {}, part, common_noise=True)
        for m in METHODS
        for part, part_seeds in enumerate((seeds[:half], seeds[half:]))
        if part_seeds
    ]  # fmt: skip
    t0 = time.time()
    done = run_jobs(jobs, workers)
    episodes = {
        m: [[o.to_dict() for part in (0, 1) if (variant, m, model_seed, part) in done
             for o in done[(variant, m, model_seed, part)][0]]]
        for m in METHODS
    }  # fmt: skip
    # one episode's trace: env 0 of the first bgr job, the block's first start state (each job has its own env 0)
    traces = done.get((variant, "bgr", model_seed, 0), (None, None))[1] or []
    report = {
        "bench": str(bench), "preset": preset_name, "env": f"{env}/{variant}", "model_seed": model_seed,
        "seeds": list(seeds), "common_noise": True, "progress_ratio": progress_ratio,
        "seconds": round(time.time() - t0, 1),
        "results": {m: _row(episodes[m][0]) for m in METHODS},
        "pairs": {m: matched_pairs(episodes[m], episodes["base"]) for m in METHODS if m != "base"},
        "episodes": episodes,
    }  # fmt: skip
    print(table(report))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.json").write_text(json.dumps(report, indent=1))
        plot_showcase(report, traces, out / "showcase.png")
        print(f"wrote {out / 'results.json'} and {out / 'showcase.png'}")
    return report


def _row(eps: list[dict]) -> dict:
    n = len(eps)
    return {
        "success": sum(e["success"] for e in eps) / n,
        "recoveries": sum(e["recoveries"] for e in eps) / n,
        "steps": sum(e["steps"] for e in eps) / n,
    }


def table(report: dict) -> str:
    n = len(report["seeds"])
    lines = [
        f"{report['env']}, {n} start states {report['seeds'][0]}..{report['seeds'][-1]}, common noise "
        f"({report['seconds']:.0f} s)",
        "| method | solved | only it | only base | sign test p | recoveries / episode | steps |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, row in report["results"].items():
        pr = report["pairs"].get(m)
        pair = f"{len(pr['only_a'])} | {len(pr['only_b'])} | {pr['sign_test_p']:.2f}" if pr else "– | – | –"
        lines.append(
            f"| {m} | {round(row['success'] * n)}/{n} | {pair} | {row['recoveries']:.1f} | {row['steps']:.0f} |"
        )
    lines.append(f"{n} start states are a demonstration, not a result: see `lerobot-bgr benchmark` for those.")
    return "\n".join(lines)


def plot_showcase(report: dict, traces: list[dict], path: Path) -> Path:
    """Left: success (filled) and recoveries (number) per method and start state. Right: one bgr episode's test."""
    from lerobot_bgr.plots import plot_trace, plt
    from lerobot_bgr.telemetry import StepRecord

    seeds = report["seeds"]
    fig, (grid, trace) = plt.subplots(1, 2, figsize=(14, 4.2), gridspec_kw={"width_ratios": [1, 1.4]})
    for row, m in enumerate(METHODS):
        by_seed = {e["seed"]: e for e in report["episodes"][m][0]}
        for col, s in enumerate(seeds):
            e = by_seed[s]
            grid.add_patch(plt.Rectangle((col, row), 0.9, 0.9, color="tab:green" if e["success"] else "lightgray"))
            if e["recoveries"]:
                grid.text(col + 0.45, row + 0.45, str(e["recoveries"]), ha="center", va="center", fontsize=9)
    grid.set_xlim(0, len(seeds))
    grid.set_ylim(0, len(METHODS))
    grid.set_yticks([i + 0.45 for i in range(len(METHODS))], METHODS)
    grid.set_xticks([i + 0.45 for i in range(len(seeds))], [str(s - seeds[0]) for s in seeds])
    grid.set_xlabel(f"start state (seed - {seeds[0]})")
    grid.set_title("green: solved; number: recoveries", fontsize=10)
    grid.invert_yaxis()
    env0 = [StepRecord.from_dict(r) for r in traces if r.get("env_index") == 0]
    if env0:
        plot_trace(trace, env0, f"bgr, start state {seeds[0]}: red = trigger, blue = recovering")
    else:
        trace.set_axis_off()
    fig.suptitle(f"{report['env']}: base vs BGR on matched start states and noise", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def calibration_path(bench: Path, env: str, model_seed: int, given: str | None) -> Path | None:
    """The calibration record the showcase uses: ``given``, else the one committed beside the checkpoints (the
    benchmark's own calibration of that model seed), else none (the paper's ratio 1); ``given="paper"``: none."""
    if given == "paper":
        return None
    if given is not None:
        if not Path(given).is_file():
            raise SystemExit(f"--calibration {given}: no such file (a `lerobot-bgr calibrate` record, or `paper`)")
        return Path(given)
    beside = bench / "models" / env / f"seed{model_seed}" / "calibration.json"
    return beside if beside.is_file() else None


def run(args: argparse.Namespace) -> dict:
    record = calibration_path(args.bench, args.env, args.model_seed, args.calibration)
    ratio = None if record is None else float(json.loads(record.read_text())["progress_ratio"])
    print(f"bgr's progress_ratio: {'1 (the paper)' if ratio is None else f'{ratio:.3f} from {record}'}")
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    return showcase(args.bench, args.preset, args.env, args.variant, seeds, args.model_seed, ratio, args.workers,
                    args.out, args.horizon)  # fmt: skip
