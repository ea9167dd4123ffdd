"""Per-step cost of BGR's decision core: ProgressMonitor.update + skew selection.

    OMP_NUM_THREADS=1 python benchmarks/core_overhead.py [--repeats 200]

For 1 and 50 envs and avoidance sets of 0..20 points (N=10 candidate chunks of H=16 steps, 3-D points) it
prints the median wall time per step and per env-step, and, as the baseline measured in the same run, the
same work done env by env in a Python loop (what a per-env wrapper would do). Goal: well under 1 ms per
env-step on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from lerobot_bgr import AvoidanceMemory, ProgressMonitor, skew_select, skew_select_batched


def _median_ms(fn, repeats: int) -> float:
    for _ in range(5):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def bench(num_envs: int, num_avoid: int, repeats: int, n: int = 10, h: int = 16, bins: int = 50) -> tuple[float, float]:
    g = torch.Generator().manual_seed(0)
    probs = torch.softmax(torch.randn(num_envs, bins, generator=g), -1)
    cands = torch.randn(num_envs, n, h, 3, generator=g)
    mem = AvoidanceMemory(num_envs, 3, capacity=max(1, num_avoid))
    for _ in range(num_avoid):
        mem.add(torch.arange(num_envs), torch.randn(num_envs, 3, generator=g))

    batched_mon = ProgressMonitor(expected_progress_per_step=1e-3, k=20, num_envs=num_envs)
    loop_mons = [ProgressMonitor(expected_progress_per_step=1e-3, k=20) for _ in range(num_envs)]
    for _ in range(21):  # fill the history so the upper bound is computed every step
        batched_mon.update(probs)
        for e, m in enumerate(loop_mons):
            m.update(probs[e : e + 1])

    def batched():
        batched_mon.update(probs)
        skew_select_batched(cands, mem.points, mem.mask)

    def loop():
        for e, m in enumerate(loop_mons):
            m.update(probs[e : e + 1])
            skew_select(cands[e], mem.env_points(e))

    return _median_ms(batched, repeats), _median_ms(loop, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); N=10 chunks, H=16, 50 bins, k=20")
    print(f"{'envs':>5} {'M':>3} | {'batched ms/step':>15} {'ms/env-step':>11} | {'loop ms/step':>12} | loop/batched")
    for num_envs in (1, 50):
        for num_avoid in (0, 1, 5, 20):
            b, lp = bench(num_envs, num_avoid, args.repeats)
            print(f"{num_envs:>5} {num_avoid:>3} | {b:15.3f} {b / num_envs:11.4f} | {lp:12.3f} | {lp / b:8.1f}x")


if __name__ == "__main__":
    main()
