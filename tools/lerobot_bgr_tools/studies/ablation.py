"""Variants of one method on the same trained models and matched start states, each paired with the first.

Every variant is a benchmark method with ``BGRConfig`` overrides, so a choice beyond the paper is measured
against the paper's behaviour on the same checkpoints, the same calibrated ``progress_ratio`` and the same start
states; the report gives, per variant, the success rate, the start states only it or only the reference solved
with an exact sign test on those, recoveries and policy time per episode.

    python benchmarks/ablation.py --bench <benchmark output dir> --env bgr_objectlift --variant test \\
        --episodes 32 --variants paper=bgr half_steps=bgr:candidate_num_inference_steps=5 \\
        --out benchmarks/results/ablation/candidate_steps_objectlift_test.json

A variant is ``name=method`` or ``name=method:field=value;field=value`` (``skew.points=heading`` for a nested
field; values are parsed as JSON where they can be, else kept as text; ``value_policy_path=<dir>`` runs the variant
with another value head on the same base). ``--bench`` is a ``lerobot-bgr
benchmark`` output directory (or one with its ``models/`` layout); the calibrated ratio is read from its
``results.json``, or from ``--calibration``: another benchmark's ``results.json`` or a ``lerobot-bgr calibrate``
record (one model). A variant's own ``progress_ratio`` wins over either. ``--common-noise`` gives every episode its
own diffusion-noise stream seeded by its start state (``evaluate(..., common_noise=True)``): the variants then
act identically on a start state until they first draw differently, so the sign test sees what they do
differently, not their noise (pair such a run only with runs made the same way).

``--shard I/N`` (with ``--common-noise``, under which an episode does not depend on which others ran beside it)
evaluates every N-th batch of the start states from batch I; any scheduler can run the N shards, each with its own
``--out``, and ``benchmarks/merge_results.py --out merged.json shard0.json shard1.json`` joins them into the report
one run would have written.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from lerobot_bgr_tools.benchmark_jobs import EvalJob, parse_shard, run_jobs
from lerobot_bgr_tools.benchmark_presets import METHODS, PRESETS
from lerobot_bgr_tools.benchmark_stats import matched_pairs
from lerobot_bgr_tools.benchmark_training import log_line, trained_checkpoints
from lerobot_bgr_tools.provenance import provenance


def parse_variant(text: str) -> tuple[str, str, dict]:
    """``name=method:a=1;skew.points=heading`` -> ``(name, method, {"a": 1, "skew": {"points": "heading"}})``."""
    name, sep, spec = text.partition("=")
    if not sep or not name:
        raise ValueError(f"variant {text!r}: expected name=method[:field=value;...]")
    method, _, fields = spec.partition(":")
    if method not in METHODS:
        raise ValueError(f"variant {name!r}: unknown method {method!r}; choose from {METHODS}")
    overrides: dict = {}
    for item in filter(None, fields.split(";")):
        key, eq, raw = item.partition("=")
        if not eq:
            raise ValueError(f"variant {name!r}: {item!r} is not field=value")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        *parents, leaf = key.split(".")
        node = overrides
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return name, method, overrides


def calibrated_ratio(record: dict, env: str, model: int) -> float | None:
    """The ``progress_ratio`` ``record`` gives ``env``'s model ``model``: a benchmark ``results.json``
    (``calibration[env][model]``) or a ``lerobot-bgr calibrate`` record (its env, any single model); None if
    the record has none for them."""
    if "progress_ratio" in record and "calibration" not in record:  # a calibrate record
        if record.get("env") != env:
            raise ValueError(f"the calibration record is for {record.get('env')!r}, not {env!r}")
        return float(record["progress_ratio"])
    return record.get("calibration", {}).get(env, {}).get(str(model), {}).get("progress_ratio")


def summarise(episodes: dict[str, list[list[dict]]], ref: str) -> dict:
    """Per variant (``episodes``: ``[model][episode]`` dicts): success, recoveries and steps per episode, and for
    every variant but the reference ``ref`` the matched-pair comparison with it."""
    results = {}
    for name, eps in episodes.items():
        flat = [e for model in eps for e in model]
        row = {
            "success": float(np.mean([e["success"] for e in flat])),
            "recoveries": float(np.mean([e["recoveries"] for e in flat])),
            "steps": float(np.mean([e["steps"] for e in flat])),
        }
        if name != ref:
            row["vs_" + ref] = matched_pairs(eps, episodes[ref])
        results[name] = row
    return results


def table(results: dict, ref: str) -> str:
    """The report's markdown table: one row per variant, paired with the reference ``ref``."""
    lines = [f"| variant | success | only it | only {ref} | sign test p | recoveries | steps |", "|---" * 7 + "|"]
    for name, row in results.items():
        pr = row.get("vs_" + ref)
        pair = f"{len(pr['only_a'])} | {len(pr['only_b'])} | {pr['sign_test_p']:.3f}" if pr else "– | – | –"
        lines.append(f"| {name} | {row['success']:.3f} | {pair} | {row['recoveries']:.2f} | {row['steps']:.0f} |")
    return "\n".join(lines)


def ablation(
    bench: Path,
    preset_name: str,
    env: str,
    variant: str,
    variants: list[tuple[str, str, dict]],
    *,
    bench_record: dict,
    episodes: int = 32,
    first_seed: int = 300_000,
    block: str = "development",
    workers: int = 1,
    executor: str = "local",
    ray_address: str | None = None,
    common_noise: bool = False,
    shard: tuple[int, int] | None = None,
    model_seeds: list[int] | None = None,
) -> dict:
    """The ablation report: every variant (``(name, method, overrides)``; the first is the reference) on the
    models under ``bench`` and the start states ``first_seed`` on (shard ``I/N`` of them with ``shard``), with
    the calibrated ratio ``bench_record`` gives each model. Raises ``ValueError`` naming what is wrong."""
    if len({v[0] for v in variants}) != len(variants):
        raise ValueError("variant names must differ")
    if shard is not None and not common_noise:
        raise ValueError("--shard needs --common-noise: without it an episode's noise depends on the episodes run "
                         "before it in its job, so shards would not give one run's episodes")  # fmt: skip
    preset = PRESETS[preset_name]
    if model_seeds is not None:
        if unknown := sorted(set(model_seeds) - set(preset.model_seeds)):
            raise ValueError(f"--model-seeds: {unknown} not in preset {preset_name} ({list(preset.model_seeds)})")
        preset = replace(preset, model_seeds=tuple(m for m in preset.model_seeds if m in model_seeds))
    every = list(range(first_seed, first_seed + episodes))
    half = (len(every) + 1) // 2
    # two jobs per variant and model (both workers help with one variant), each its half of the start states in
    # evaluation batches; a shard takes every N-th of those batches, so every episode runs in the batch it runs in
    # without shards (the same neighbours: batched arithmetic is the same to the last bit)
    bs = preset.batch_size
    batches = [(k, h[b : b + bs]) for k, h in enumerate((every[:half], every[half:])) for b in range(0, len(h), bs)]
    mine = batches if shard is None else batches[shard[0] :: shard[1]]
    halves = [[s for k, batch in mine if k == part for s in batch] for part in (0, 1)]
    seeds = [s for h in halves for s in h]
    if not seeds:
        raise ValueError(f"--shard {shard[0]}/{shard[1]} holds none of the {episodes} start states (batches of "
                         f"{preset.batch_size}): use fewer shards")  # fmt: skip
    horizon = preset.horizon_of(env)
    jobs = []
    for model in preset.model_seeds:
        ckpts = trained_checkpoints(bench, env, model)
        if missing := [str(c) for c in ckpts if not c.is_dir()]:
            raise ValueError(f"missing checkpoints: {missing}")
        ratio = calibrated_ratio(bench_record, env, model)
        for i, (name, method, over) in enumerate(variants):
            over = ({"progress_ratio": ratio} if method.startswith("bgr") and ratio is not None else {}) | over
            base, value = ckpts
            if "value_policy_path" in over:  # another value head on the same base (e.g. a failure-aware one)
                over = dict(over)
                value = Path(over.pop("value_policy_path"))
                if not value.is_dir():
                    raise ValueError(f"variant {name!r}: value_policy_path {value} is not a directory")
            for part, chunk in enumerate(halves):
                if not chunk:
                    continue
                job = EvalJob(
                    env, variant, method, model, base, value, preset, chunk, horizon, over, 2 * i + part,
                    common_noise,
                )  # fmt: skip
                jobs.append(job)
    log_line(f"{env}/{variant}: {', '.join(v[0] for v in variants)} on start states {seeds[0]}..{seeds[-1]}")
    t0 = time.time()
    # before the run: the commit recorded is the code that ran, not whatever the checkout holds when it ends
    record = provenance(preset_name, vars(preset), first_seed, episodes, block, common_noise=common_noise)
    done = run_jobs(jobs, workers, executor, ray_address)
    per_variant = {
        name: [
            [o.to_dict() for part in (0, 1) if halves[part] for o in done[(variant, method, model, 2 * i + part)][0]]
            for model in preset.model_seeds
        ]
        for i, (name, method, _) in enumerate(variants)
    }
    report: dict = {
        "bench": str(bench),
        "preset": preset_name,
        "env": f"{env}/{variant}",
        "seeds": seeds,
        "model_seeds": list(preset.model_seeds),
        "variants": {name: {"method": m, "overrides": o} for name, m, o in variants},
        "common_noise": common_noise,
        "seconds": round(time.time() - t0, 1),
        "provenance": record,
    }
    if shard is not None:
        report["shard"] = list(shard)
    return report | {"results": summarise(per_variant, variants[0][0]), "episodes": per_variant}


def merge_shards(parts: list[dict]) -> dict:
    """One ablation report from the reports of its shards ``0/N .. N-1/N``: each variant's episodes joined in
    start-state order and summarised again; the shards must be of one run (the same settings and block)."""
    n = parts[0].get("shard", [0, 0])[1]
    if sorted(tuple(p.get("shard", ())) for p in parts) != [(i, n) for i in range(n)]:
        raise SystemExit(f"shards {[p.get('shard') for p in parts]}: need each of 0/{n} .. {n - 1}/{n} once")
    first = parts[0]
    for p in parts[1:]:
        for k in ("bench", "preset", "env", "model_seeds", "variants", "common_noise"):
            if p[k] != first[k]:
                raise SystemExit(f"the shards differ in {k}: they are not shards of one run")
        if p["provenance"]["start_states"] != first["provenance"]["start_states"]:
            raise SystemExit("the shards differ in their start-state block: they are not shards of one run")
    episodes = {
        name: [sorted((e for p in parts for e in p["episodes"][name][m]), key=lambda e: e["seed"])
               for m in range(len(first["model_seeds"]))]
        for name in first["variants"]
    }  # fmt: skip
    block = first["provenance"]["start_states"]
    seeds = sorted(s for p in parts for s in p["seeds"])
    if seeds != list(range(block["first"], block["first"] + block["count"])):
        raise SystemExit(f"the shards hold start states {seeds[0]}..{seeds[-1]} ({len(seeds)}), not the block {block}")
    merged = {k: v for k, v in first.items() if k not in ("shard", "seconds", "results", "episodes")}
    merged |= {"seeds": seeds, "seconds": round(sum(p["seconds"] for p in parts), 1)}
    merged["parts"] = [{"shard": p["shard"], "seconds": p["seconds"], "provenance": p["provenance"]} for p in parts]
    return merged | {"results": summarise(episodes, next(iter(first["variants"]))), "episodes": episodes}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bench", type=Path, required=True, help="a benchmark output directory (its models/)")
    p.add_argument("--preset", default=None, help="the preset the models were trained with (default: results.json's)")
    p.add_argument(
        "--calibration", type=Path, default=None,
        help="a results.json or a lerobot-bgr calibrate record with the calibrated ratio",
    )  # fmt: skip
    p.add_argument("--env", required=True)
    p.add_argument("--variant", required=True)
    p.add_argument(
        "--variants", nargs="+", required=True, help="name=method[:field=value;...]; the first is the reference"
    )
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--first-seed", type=int, default=300_000, help="start states away from the benchmark's")
    p.add_argument(
        "--block",
        choices=("development", "held-out"),
        default="development",
        help="what these start states are for, recorded in the output's provenance",
    )
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--executor", choices=("local", "ray"), default="local", help="as lerobot-bgr benchmark's")
    p.add_argument("--ray-address", default=None, help="a Ray cluster's address (with --executor ray)")
    p.add_argument(
        "--common-noise", action="store_true", help="each episode its own noise stream, seeded by its start state"
    )
    p.add_argument(
        "--shard", type=parse_shard, default=None, metavar="I/N",
        help="evaluate only shard I of N (0-based) of the start states (needs --common-noise); "
        "benchmarks/merge_results.py joins the shards' --out files",
    )  # fmt: skip
    p.add_argument(
        "--model-seeds", nargs="+", type=int, default=None, help="only these of the preset's model seeds (default: all)"
    )
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    try:
        variants = [parse_variant(v) for v in args.variants]
    except ValueError as e:
        raise SystemExit(str(e)) from None
    cal_path = args.calibration or args.bench / "results.json"
    bench = json.loads(cal_path.read_text()) if cal_path.is_file() else {}
    preset_name = args.preset or bench.get("preset")
    if preset_name not in PRESETS:
        raise SystemExit(f"name the models' preset with --preset (one of {sorted(PRESETS)}); got {preset_name!r}")
    try:
        report = ablation(
            args.bench, preset_name, args.env, args.variant, variants, bench_record=bench, episodes=args.episodes,
            first_seed=args.first_seed, block=args.block, workers=args.workers, executor=args.executor,
            ray_address=args.ray_address, common_noise=args.common_noise, shard=args.shard,
            model_seeds=args.model_seeds,
        )  # fmt: skip
    except ValueError as e:
        raise SystemExit(f"{e}" if "calibration record" not in str(e) else f"--calibration {cal_path}: {e}") from None
    print(table(report["results"], variants[0][0]))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
