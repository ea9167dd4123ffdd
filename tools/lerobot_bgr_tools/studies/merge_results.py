"""Merge ``lerobot-bgr benchmark`` runs of one preset into one results folder: runs over disjoint tasks (e.g.
``--tasks bgr_so101`` and ``--tasks bgr_fetch`` run apart), or the shards of one run (``--shard 0/2`` and
``--shard 1/2``, each with its own ``--output``), whose episodes are joined in start-state order and summarised
again, or runs of one preset over disjoint model seeds (``--model-seeds 0`` and ``--model-seeds 1``), whose
per-model episodes, calibrations and gates are put side by side in model-seed order. Writes ``results.json``,
``results.md``, ``success.png``, ``trigger_times.png``, and each run's trace / grasp-point figures copied over.

    python benchmarks/merge_results.py --out benchmarks/results/quick_peers runs/so101 runs/fetch
    python benchmarks/merge_results.py --out runs/caddy runs/caddy_shard0 runs/caddy_shard1
    python benchmarks/merge_results.py --out outputs/heldout/both outputs/heldout/seed0 outputs/heldout/seed1

Given files instead of folders, it joins the ``--out`` reports of the shards of one ``benchmarks/ablation.py`` run
(``--shard I/N``) into the report one run would have written:

    python benchmarks/merge_results.py --out runs/ablation.json runs/ablation_0.json runs/ablation_1.json
"""

from __future__ import annotations

import argparse
import ast
import json
import shutil
from pathlib import Path

from lerobot_bgr_tools.benchmark_report import write_report

PER_KEY = ("success", "time_to_success", "time_to_success_with_recovery", "recoveries", "detection_delay",
           "unflagged_triggers", "episodes")  # fmt: skip
PER_TASK = ("calibration", "expert_mean_length", "gate", "gate_label")


def merge_shards(parts: list[dict]) -> dict:
    """One results dict from the shards ``0/N .. N-1/N`` of one run: episodes joined by start state, every
    summary recomputed from them; calibration and gate (redone in each shard) must agree."""
    from lerobot_bgr_tools.benchmark_presets import PRESETS
    from lerobot_bgr_tools.evaluate import EpisodeOutcome, summarize

    first = parts[0]
    n = first["shard"][1]
    if sorted(tuple(p.get("shard", ())) for p in parts) != [(i, n) for i in range(n)]:
        raise SystemExit(f"shards {[p.get('shard') for p in parts]}: need each of 0/{n} .. {n - 1}/{n} once")
    for p in parts[1:]:
        for k in ("preset", "config", *PER_TASK):
            if p.get(k) != first.get(k):
                raise SystemExit(f"the shards differ in {k}: they are not shards of one run")
    merged = {k: v for k, v in first.items() if k not in (*PER_KEY, "shard", "wall_s")}
    merged.update({k: {} for k in PER_KEY})
    for key in first["episodes"]:
        env_type = key.split("/")[0]
        horizon = PRESETS[first["preset"]].horizon_of(env_type)
        for method in first["episodes"][key]:
            per_model = [sorted((e for p in parts for e in p["episodes"][key][method][m]), key=lambda e: e["seed"])
                         for m in range(len(first["episodes"][key][method]))]  # fmt: skip
            merged["episodes"].setdefault(key, {})[method] = per_model
            for metric, value in summarize([[EpisodeOutcome(**e) for e in m] for m in per_model], horizon).items():
                merged[metric].setdefault(key, {})[method] = value
    merged["wall_s"] = sum(p["wall_s"] for p in parts)
    merged["parts"] = [{"shard": p["shard"], "wall_s": p["wall_s"], "provenance": p.get("provenance")} for p in parts]
    return merged


def _model_seeds(run: dict) -> tuple[int, ...]:
    """The model seeds a run evaluated (its config keeps them as the preset's ``str``)."""
    return tuple(ast.literal_eval(run["config"].get("model_seeds", "()")))


def _shared(records: list[dict | None]) -> dict:
    """The fields every record has with the same value (e.g. the start-state block of several runs' provenance)."""
    records = [r or {} for r in records]
    return {k: v for k, v in records[0].items() if all(r.get(k) == v for r in records[1:])}


def _adversarial_objects(run: dict) -> list[str] | None:
    """The object ids a run's ``--adversarial-objects`` selection put on the ``adversarial`` variant (None: the
    built-in split). Where the file lay and which base searched may differ between runs; the objects may not."""
    selection = (run.get("provenance") or {}).get("adversarial_objects")
    return list(selection["selected"]) if selection else None


def merge_model_seeds(parts: list[dict]) -> dict:
    """One results dict from runs of one preset, settings and start states that differ only in their model seeds
    (``--model-seeds``): the per-model episode lists side by side in model-seed order, every summary recomputed
    from them, calibration and gate joined per model seed and the below-the-gate label recomputed."""
    from lerobot_bgr_tools.benchmark_presets import PRESETS
    from lerobot_bgr_tools.evaluate import EpisodeOutcome, summarize

    seeds = [_model_seeds(p) for p in parts]
    flat = [s for run in seeds for s in run]
    if len(set(flat)) != len(flat):
        raise SystemExit(f"model seeds {seeds}: a model seed appears in more than one run")
    first = parts[0]
    for p in parts[1:]:
        diff = sorted(k for k in set(p["config"]) | set(first["config"])
                      if k != "model_seeds" and p["config"].get(k) != first["config"].get(k))  # fmt: skip
        if p["preset"] != first["preset"] or diff:
            raise SystemExit(f"the runs differ in preset or settings ({diff}): they cannot be merged into one table")
        if set(p["episodes"]) != set(first["episodes"]):
            raise SystemExit(f"the runs cover different task variants: {sorted(first['episodes'])} vs "
                             f"{sorted(p['episodes'])}")  # fmt: skip
        starts = lambda run: (run.get("provenance") or {}).get("start_states")  # noqa: E731
        if starts(p) != starts(first):
            raise SystemExit(f"the runs used different start states: {starts(first)} vs {starts(p)}")
        if _adversarial_objects(p) != _adversarial_objects(first):
            raise SystemExit(f"the runs used different adversarial objects (--adversarial-objects): "
                             f"{_adversarial_objects(first)} vs {_adversarial_objects(p)}")  # fmt: skip
    order = sorted(range(len(parts)), key=lambda i: seeds[i][0])
    parts, seeds = [parts[i] for i in order], [seeds[i] for i in order]
    merged = {k: v for k, v in first.items() if k not in (*PER_KEY, *PER_TASK, "wall_s", "provenance")}
    merged["config"] = {**first["config"], "model_seeds": str(tuple(sorted(flat)))}
    merged.update({k: {} for k in PER_KEY})
    for key in first["episodes"]:
        env_type = key.split("/")[0]
        horizon = PRESETS[first["preset"]].horizon_of(env_type)
        for method in first["episodes"][key]:
            per_model = [m for p in parts for m in p["episodes"][key][method]]
            merged["episodes"].setdefault(key, {})[method] = per_model
            for metric, value in summarize([[EpisodeOutcome(**e) for e in m] for m in per_model], horizon).items():
                merged[metric].setdefault(key, {})[method] = value
    for k in ("calibration", "gate"):
        for p in parts:
            for env_type, per_seed in p.get(k, {}).items():
                merged.setdefault(k, {}).setdefault(env_type, {}).update(per_seed)
    for env_type, gate in merged.get("gate", {}).items():
        below = [int(s) for s, g in gate.items() if not g["passed"]]
        merged.setdefault("gate_label", {})[env_type] = f"base below the gate (model seeds {below})" if below else ""
    merged["expert_mean_length"] = first.get("expert_mean_length", {})
    merged["provenance"] = _shared([p.get("provenance") for p in parts])
    if _adversarial_objects(first) is not None:  # the same objects (checked above), found by one search or several
        merged["provenance"]["adversarial_objects"] = [p["provenance"]["adversarial_objects"] for p in parts]
    merged["wall_s"] = sum(p["wall_s"] for p in parts)
    merged["parts"] = [{"model_seeds": list(s), "wall_s": p["wall_s"], "provenance": p.get("provenance")}
                       for s, p in zip(seeds, parts, strict=True)]  # fmt: skip
    return merged


def merge(parts: list[dict]) -> dict:
    """One results dict from runs of the same preset and config whose tasks do not overlap (or, where every run
    is a shard, :func:`merge_shards`; where the runs differ in their model seeds only, :func:`merge_model_seeds`)."""
    if all("shard" in p for p in parts):
        return merge_shards(parts)
    if len({_model_seeds(p) for p in parts}) == len(parts) > 1:
        return merge_model_seeds(parts)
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
        {
            "tasks": sorted({k.split("/")[0] for k in p["success"]}),
            "wall_s": p["wall_s"],
            "provenance": p.get("provenance"),
        }
        for p in parts  # fmt: skip
    ]
    return merged


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, nargs="+",
                    help="benchmark output folders (each with results.json), or the --out files of the shards of "
                    "one benchmarks/ablation.py run")  # fmt: skip
    ap.add_argument("--out", type=Path, required=True, help="the merged folder (benchmark runs) or file (ablations)")
    args = ap.parse_args()
    if all(r.is_file() for r in args.runs):  # ablation reports
        from lerobot_bgr_tools.studies.ablation import merge_shards as merge_ablation_shards
        from lerobot_bgr_tools.studies.ablation import table

        reports = [json.loads(r.read_text()) for r in args.runs]
        if not all("variants" in r for r in reports):
            raise SystemExit("files given: expected benchmarks/ablation.py reports (with 'variants')")
        merged = merge_ablation_shards(reports)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(merged, indent=1))
        print(table(merged["results"], next(iter(merged["variants"]))))
        print(f"wrote {args.out} ({len(merged['seeds'])} start states from {len(reports)} shards)")
        return
    if missing := [str(r) for r in args.runs if not (r / "results.json").is_file()]:
        raise SystemExit(f"no results.json in {missing}")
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
