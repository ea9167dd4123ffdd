"""Which of the base's successes each method cut, and when: on the start states the bare base solved, how often a
method's first trigger came before the step at which the base succeeded, and at which steps.

Where the methods share their noise up to the first trigger (``--common-noise``, the default of today's runs), a
method acts as the base does until then, so a first trigger before the base's success step cut an attempt that
was going to succeed. With independent noise (older runs) the comparison is by start state only: the method's
first attempt is another draw, and the count is an estimate of the same thing.

    python benchmarks/cut_successes.py benchmarks/results/quick_peers/results.json --key bgr_fetch/train
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def cut_successes(results: dict, key: str, reference: str = "base") -> dict:
    """Per method of ``results`` (a benchmark ``results.json``) on ``key``: the (model seed, start state) pairs
    ``reference`` solved, those the method's first trigger came before ``reference``'s success step on, the
    trigger and success steps of each, and the method's success on the pairs ``reference`` solved."""
    per_method = results["episodes"][key]
    ref = {(m, e["seed"]): e for m, eps in enumerate(per_method[reference]) for e in eps}
    solved = sorted(k for k, e in ref.items() if e["success"])
    out = {"key": key, "reference": reference, "solved_by_reference": len(solved),
           "common_noise": (results.get("provenance") or {}).get("common_noise"), "methods": {}}  # fmt: skip
    for method, per_model in per_method.items():
        if method == reference:
            continue
        eps = {(m, e["seed"]): e for m, model in enumerate(per_model) for e in model}
        cut = [(eps[k]["trigger_steps"][0], ref[k]["policy_steps"]) for k in solved
               if eps[k]["trigger_steps"] and eps[k]["trigger_steps"][0] < ref[k]["policy_steps"]]  # fmt: skip
        out["methods"][method] = {
            "cut": len(cut),
            "first_trigger_steps": [t for t, _ in cut],
            "reference_success_steps": [s for _, s in cut],
            "median_first_trigger": float(np.median([t for t, _ in cut])) if cut else None,
            "still_solved": sum(bool(eps[k]["success"]) for k in solved),
        }
    return out


def table(report: dict) -> str:
    ref, n = report["reference"], report["solved_by_reference"]
    lines = [f"{report['key']}: the {n} start states `{ref}` solved",
             f"| method | cut before `{ref}`'s success | median first trigger (step) | still solved |",
             "|---|---|---|---|"]  # fmt: skip
    for method, row in report["methods"].items():
        med = "–" if row["median_first_trigger"] is None else f"{row['median_first_trigger']:.0f}"
        lines.append(f"| {method} | {row['cut']} / {n} | {med} | {row['still_solved']} / {n} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", type=Path, help="a benchmark results.json")
    ap.add_argument("--key", nargs="+", default=None, help="env/variant keys (default: all of them)")
    ap.add_argument("--reference", default="base")
    args = ap.parse_args()
    results = json.loads(args.results.read_text())
    for key in args.key or list(results["episodes"]):
        if key not in results["episodes"]:
            raise SystemExit(f"{args.results} has no {key!r}; it has {sorted(results['episodes'])}")
        print(table(cut_successes(results, key, args.reference)), end="\n\n")


if __name__ == "__main__":
    main()
