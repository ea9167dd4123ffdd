"""``lerobot-bgr demo``: Algorithm 1 on the synthetic point world, four methods on matched seeds."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # torch is imported by run_demo, not by `lerobot-bgr demo --help`
    from lerobot_bgr.synthetic import EpisodeResult


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=100, help="matched seeds per method (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="first seed; episode i uses seed + i")
    parser.add_argument("--horizon", type=int, default=250, help="steps per episode, recovery included")
    parser.add_argument("--k", type=int, default=10, help="monitor look-back in steps (expert needs 40)")
    parser.add_argument("--n-std", type=float, default=2.0)
    parser.add_argument("--num-samples", type=int, default=10, help="chunks sampled once a failure is known")
    parser.add_argument("--out", type=Path, default=Path("outputs/demo"), help="where to write plots and JSON")
    parser.add_argument("--no-plots", action="store_true")


def summarize(results: dict[str, list[EpisodeResult]]) -> dict[str, dict[str, float]]:
    out = {}
    for mode, res in results.items():
        n = len(res)
        succ = sum(r.success for r in res) / n
        out[mode] = {
            "success": succ,
            "success_stderr": math.sqrt(succ * (1 - succ) / n),
            "mean_steps": sum(r.steps for r in res) / n,
            "mean_recoveries": sum(r.recoveries for r in res) / n,
            "n_episodes": n,
        }
    return out


def run(args: argparse.Namespace) -> dict:
    """``lerobot-bgr`` subcommand: the parsed flags passed to :func:`run_demo`."""
    return run_demo(
        episodes=args.episodes,
        seed=args.seed,
        horizon=args.horizon,
        k=args.k,
        n_std=args.n_std,
        num_samples=args.num_samples,
        out=args.out,
        plots=not args.no_plots,
    )


def run_demo(
    *,
    episodes: int = 100,
    seed: int = 0,
    horizon: int = 250,
    k: int = 10,
    n_std: float = 2.0,
    num_samples: int = 10,
    out: Path = Path("outputs/demo"),
    plots: bool = True,
) -> dict:
    """The four methods on ``episodes`` matched seeds of the synthetic point world; prints the table and an
    example episode, writes ``summary.json`` (and ``demo.png`` with ``plots``) to ``out``."""
    from tqdm import tqdm

    from lerobot_bgr.algorithm import MODES
    from lerobot_bgr.synthetic import PointWorld, run_episode

    if episodes < 1:
        raise SystemExit("--episodes must be >= 1")
    world = PointWorld()
    seeds = list(range(seed, seed + episodes))
    results: dict[str, list[EpisodeResult]] = {}
    for mode in MODES:
        results[mode] = [
            run_episode(world, mode, s, horizon=horizon, k=k, n_std=n_std, num_samples=num_samples)
            for s in tqdm(seeds, desc=f"{mode:>11}", leave=False)
        ]
    summary = summarize(results)
    print(
        f"Synthetic point world: {world.num_goals} goals, {world.num_blocked} blocked per episode (hidden), "
        f"expert needs {world.expert_length} steps; horizon {horizon}, k={k}, n_std={n_std}, "
        f"seeds {seeds[0]}..{seeds[-1]}"
    )
    print(f"{'method':>12} | success       | steps | recoveries")
    for mode, s in summary.items():
        print(
            f"{mode:>12} | {s['success']:.2f} ± {s['success_stderr']:.2f}   | {s['mean_steps']:5.1f} | "
            f"{s['mean_recoveries']:.2f}"
        )
    example = next((r for r in results["bgr"] if r.recoveries > 0), results["bgr"][0])
    seed_of_example = seeds[results["bgr"].index(example)]
    print(
        f"\nbgr, seed {seed_of_example}: triggers at steps {example.trigger_steps}, "
        f"{'success' if example.success else 'failure'} after {example.steps} steps"
    )
    for rec in example.records:
        if rec.triggered:
            print(
                f"  step {rec.step:3d}: delta upper bound {rec.delta_upper_bound:+.3f} < threshold "
                f"{rec.threshold:.3f} -> recover, remember failure #{rec.num_avoid}"
            )
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if plots:
        from lerobot_bgr.plots import plot_demo

        path = plot_demo(world, results, summary, example, out / "demo.png")
        print(f"\nwrote {path} and {out / 'summary.json'}")
    return summary
