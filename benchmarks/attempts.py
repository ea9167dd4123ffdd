"""How a benchmark's attempts went, per method: which succeeded, how long they ran, where they went.

Reads a ``results.json`` of ``lerobot-bgr benchmark`` (one ``--key`` such as ``bgr_caddy/test``) or a file written
by ``benchmarks/more_seeds.py`` or ``benchmarks/ablation.py``. Says whether a recovery method's shortfall against
the base comes from cutting the base's own successes (``cut``: the method triggered before the step at which the
base solved that start state) or from retries that do not succeed; how the cut attempts split by whether they had
commanded a grasp and whether the env flagged a failure in them (files that record it); on CaddyGrasp, also which
affordance each attempt went to.

    python benchmarks/attempts.py benchmarks/results/quick/more_seeds_bgr_caddy_test.json
    python benchmarks/attempts.py benchmarks/results/quick/results.json --key bgr_caddy/train
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_bgr_tools.attempts import (
    affordance_outcomes,
    attempt_lengths,
    attempt_outcomes,
    cut_successes,
    failure_kinds,
)
from lerobot_bgr_tools.benchmark_presets import METHODS


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results", type=Path, help="results.json of a benchmark, or a more_seeds.py output")
    p.add_argument("--key", default=None, help="env/variant in a results.json, e.g. bgr_caddy/test")
    args = p.parse_args()
    data = json.loads(args.results.read_text())
    if "env" in data:  # more_seeds.py: one variant
        key, episodes = data["env"], data["episodes"]
    else:
        if args.key not in data.get("episodes", {}):
            raise SystemExit(f"--key must be one of {sorted(data.get('episodes', {}))}")
        key, episodes = args.key, data["episodes"][args.key]
    # a benchmark's methods in their order; an ablation.py file's variants as it ran them
    methods = [m for m in METHODS if m in episodes] + [m for m in episodes if m not in METHODS]
    n = sum(len(model) for model in episodes[methods[0]])
    print(f"{key}: {n} episodes per method")
    base = episodes.get("base")
    if base:
        steps = sorted(e["steps"] for model in base for e in model if e["success"])
        print(f"  base success steps: {steps}")
    for m in methods:
        o = attempt_outcomes(episodes[m])
        line = f"  {m:>11}: first attempts solved {o['first'][0]}/{o['first'][1]}, retries solved "
        line += f"{o['retries'][0]}/{o['retries'][1]}"
        lengths = [x for model in episodes[m] for e in model for x in attempt_lengths(e)]
        if lengths:
            p50, p90, top = np.percentile(lengths, [50, 90, 100])
            line += f"; triggered attempts ran {p50:.0f} policy steps (median), {p90:.0f} (90 %), {top:.0f} (max)"
        if base and m != "base":
            cut = cut_successes(episodes[m], base)
            line += f"; triggered before the base's success on {len(cut)} of its {len(steps)} successes"
            line += f" ({sum(b > 150 for _, b in cut)} of those took the base over 150 steps)"
        print(line)
        kinds = failure_kinds(episodes[m]) if m != "base" else None
        if kinds:
            print(
                f"  {'':>11}  cut attempts (grasp commanded / env flagged a failure): "
                + ", ".join(f"{k} {v}" for k, v in kinds.items())
            )
        if key.startswith("bgr_caddy/") and m != "base":
            cells = ", ".join(f"{a} {k}/{t}" for a, (k, t) in affordance_outcomes(episodes[m]).items())
            print(f"  {'':>11}  attempts by nearest affordance (solved/all): {cells}")


if __name__ == "__main__":
    main()
