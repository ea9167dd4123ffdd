"""Which points of a candidate should skew judge? The paper's whole chunk vs its end point vs where it is heading,
for full BGR on the synthetic point world, on matched seeds (same blocked goals and base-policy noise per seed).

    python benchmarks/skew_points.py --episodes 300

Prints success per variant, the ratio to the paper's ``chunk`` and the exact sign test on the seeds only one of
the pair solved, and the same for steps to success (failures count as the horizon); writes the table as JSON
(``--out``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tqdm import tqdm

from lerobot_bgr.skew import SKEW_POINTS
from lerobot_bgr.synthetic import PointWorld, run_episode
from lerobot_bgr_tools.benchmark_stats import sign_test, wilson


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=int, default=250)
    p.add_argument("--k", type=int, default=10)
    p.add_argument("--num-samples", type=int, default=10)
    p.add_argument("--heading-gain", type=float, default=1.0)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/skew_points/point_world.json"))
    args = p.parse_args()
    world, seeds, t0 = PointWorld(), range(args.seed, args.seed + args.episodes), time.time()
    success: dict[str, list[bool]] = {}
    steps: dict[str, list[int]] = {}
    for points in SKEW_POINTS:
        eps = [
            run_episode(world, "bgr", s, horizon=args.horizon, k=args.k, num_samples=args.num_samples,
                        skew_points=points, heading_gain=args.heading_gain)
            for s in tqdm(seeds, desc=points, leave=False)
        ]  # fmt: skip
        success[points] = [e.success for e in eps]
        steps[points] = [e.steps if e.success else args.horizon for e in eps]  # failures count as the horizon
    ref = success["chunk"]
    rows = {}
    print(f"bgr on the synthetic point world, {args.episodes} matched seeds from {args.seed}, N={args.num_samples}")
    print(f"{'skew points':>12} | success | 95% CI        | ratio to chunk | only this / only chunk | sign test p "
          f"| mean steps | steps ratio to chunk | faster / slower seeds")  # fmt: skip
    for points, ok in success.items():
        k, n = sum(ok), len(ok)
        lo, hi = wilson(k, n)
        wins = sum(a and not b for a, b in zip(ok, ref, strict=True))
        losses = sum(b and not a for a, b in zip(ok, ref, strict=True))
        rows[points] = {"success": k / n, "ci95": [lo, hi], "ratio_to_chunk": (k / sum(ref)) if sum(ref) else None,
                        "only_this": wins, "only_chunk": losses, "sign_test_p": sign_test(wins, losses)}  # fmt: skip
        st, st_ref = steps[points], steps["chunk"]
        faster = sum(a < b for a, b in zip(st, st_ref, strict=True))
        slower = sum(a > b for a, b in zip(st, st_ref, strict=True))
        rows[points] |= {"mean_steps": sum(st) / n, "steps_ratio_to_chunk": sum(st) / sum(st_ref),
                         "faster_seeds": faster, "slower_seeds": slower,
                         "steps_sign_test_p": sign_test(faster, slower)}  # fmt: skip
        r = rows[points]
        print(f"{points:>12} | {r['success']:.3f}   | {lo:.3f}–{hi:.3f}   | {r['ratio_to_chunk'] or float('nan'):.3f}"
              f"          | {wins:>4} / {losses:<4}            | {r['sign_test_p']:.3f}       "
              f"| {r['mean_steps']:10.1f} | {r['steps_ratio_to_chunk']:20.3f} | {faster} / {slower} "
              f"(p {r['steps_sign_test_p']:.3f})")  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "results": rows,
                                    "wall_s": round(time.time() - t0, 1)}, indent=1))  # fmt: skip
    print(f"wrote {args.out} ({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
