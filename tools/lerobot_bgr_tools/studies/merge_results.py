"""Merge ``lerobot-bgr benchmark`` runs of one preset over disjoint tasks (e.g. ``--tasks bgr_so101`` and
``--tasks bgr_fetch`` run apart) into one results folder: ``results.json``, ``results.md``, ``success.png``,
``trigger_times.png``, and each run's trace / grasp-point figures copied over.

    python benchmarks/merge_results.py --out benchmarks/results/quick_peers runs/so101 runs/fetch
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from lerobot_bgr_tools.benchmark_report import write_report

PER_KEY = ("success", "time_to_success", "time_to_success_with_recovery", "recoveries", "detection_delay",
           "unflagged_triggers", "episodes")  # fmt: skip
PER_TASK = ("calibration", "expert_mean_length", "gate", "gate_label")


def merge(parts: list[dict]) -> dict:
    """One results dict from runs of the same preset and config whose tasks do not overlap."""
    first = parts[0]
    for p in parts[1:]:  # the same preset settings, except which of its tasks each run did (--tasks)
        diff = sorted(k for k in set(p["config"]) | set(first["config"]) - {"tasks"}
                      if k != "tasks" and p["config"].get(k) != first["config"].get(k))  # fmt: skip
        if p["preset"] != first["preset"] or diff:
            raise SystemExit(f"the runs differ in preset or settings ({diff}): they cannot be merged into one table")
    config = {**first["config"], "tasks": " + ".join(p["config"]["tasks"] for p in parts)}
    merged = {"preset": first["preset"], "config": config, **{k: {} for k in PER_KEY + PER_TASK}}
    for p in parts:
        for k in PER_KEY + PER_TASK:
            overlap = set(merged[k]) & set(p.get(k, {}))
            if overlap:
                raise SystemExit(f"{k}: {sorted(overlap)} appear in more than one run")
            merged[k].update(p.get(k, {}))
    merged["wall_s"] = sum(p["wall_s"] for p in parts)
    merged["parts"] = [
        {"tasks": sorted({k.split("/")[0] for k in p["success"]}), "wall_s": p["wall_s"],
         "provenance": p.get("provenance")}
        for p in parts  # fmt: skip
    ]
    return merged


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, nargs="+", help="benchmark output folders (each with results.json)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    parts = [json.loads((r / "results.json").read_text()) for r in args.runs]
    merged = merge(parts)
    args.out.mkdir(parents=True, exist_ok=True)
    for run in args.runs:
        for fig in [*run.glob("trace_*.png"), *run.glob("grasp_points_*.png")]:
            if fig.resolve() != (args.out / fig.name).resolve():
                shutil.copy(fig, args.out / fig.name)
    write_report(merged, {}, args.out)
    print(f"wrote {args.out / 'results.json'} and {args.out / 'results.md'} ({len(merged['success'])} task variants)")


if __name__ == "__main__":
    main()
