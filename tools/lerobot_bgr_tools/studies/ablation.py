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
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from lerobot_bgr_tools.benchmark_jobs import EvalJob, run_jobs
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
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    try:
        variants = [parse_variant(v) for v in args.variants]
    except ValueError as e:
        raise SystemExit(str(e)) from None
    if len({v[0] for v in variants}) != len(variants):
        raise SystemExit("variant names must differ")
    cal_path = args.calibration or args.bench / "results.json"
    bench = json.loads(cal_path.read_text()) if cal_path.is_file() else {}
    preset_name = args.preset or bench.get("preset")
    if preset_name not in PRESETS:
        raise SystemExit(f"name the models' preset with --preset (one of {sorted(PRESETS)}); got {preset_name!r}")
    preset = PRESETS[preset_name]
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    horizon = preset.horizon_of(args.env)
    half = (len(seeds) + 1) // 2
    jobs = []
    for model in preset.model_seeds:
        ckpts = trained_checkpoints(args.bench, args.env, model)
        if missing := [str(c) for c in ckpts if not c.is_dir()]:
            raise SystemExit(f"missing checkpoints: {missing}")
        try:
            ratio = calibrated_ratio(bench, args.env, model)
        except ValueError as e:
            raise SystemExit(f"--calibration {cal_path}: {e}") from None
        for i, (_, method, over) in enumerate(variants):
            over = ({"progress_ratio": ratio} if method.startswith("bgr") and ratio is not None else {}) | over
            base, value = ckpts
            if "value_policy_path" in over:  # another value head on the same base (e.g. a failure-aware one)
                over = dict(over)
                value = Path(over.pop("value_policy_path"))
                if not value.is_dir():
                    raise SystemExit(f"variant {variants[i][0]!r}: value_policy_path {value} is not a directory")
            for part, chunk in enumerate((seeds[:half], seeds[half:])):
                job = EvalJob(
                    args.env, args.variant, method, model, base, value, preset, chunk, horizon, over, 2 * i + part,
                    args.common_noise,
                )
                jobs.append(job)
    log_line(f"{args.env}/{args.variant}: {', '.join(v[0] for v in variants)} on start states {seeds[0]}..{seeds[-1]}")
    t0 = time.time()
    done = run_jobs(jobs, args.workers, args.executor, args.ray_address)
    episodes = {
        name: [
            [o.to_dict() for part in (0, 1) for o in done[(args.variant, method, model, 2 * i + part)][0]]
            for model in preset.model_seeds
        ]
        for i, (name, method, _) in enumerate(variants)
    }
    ref = variants[0][0]
    report: dict = {
        "bench": str(args.bench),
        "preset": preset_name,
        "env": f"{args.env}/{args.variant}",
        "seeds": seeds,
        "model_seeds": list(preset.model_seeds),
        "variants": {name: {"method": m, "overrides": o} for name, m, o in variants},
        "common_noise": args.common_noise,
        "seconds": round(time.time() - t0, 1),
        "provenance": provenance(
            preset_name, vars(preset), args.first_seed, args.episodes, args.block, common_noise=args.common_noise
        ),
    }
    for name, eps in episodes.items():
        flat = [e for model in eps for e in model]
        row = {
            "success": float(np.mean([e["success"] for e in flat])),
            "recoveries": float(np.mean([e["recoveries"] for e in flat])),
            "steps": float(np.mean([e["steps"] for e in flat])),
        }
        if name != ref:
            row["vs_" + ref] = matched_pairs(eps, episodes[ref])
        report.setdefault("results", {})[name] = row
    print(f"| variant | success | only it | only {ref} | sign test p | recoveries | steps |")
    print("|---|---|---|---|---|---|---|")
    for name, row in report["results"].items():
        pr = row.get("vs_" + ref)
        pair = f"{len(pr['only_a'])} | {len(pr['only_b'])} | {pr['sign_test_p']:.3f}" if pr else "– | – | –"
        print(f"| {name} | {row['success']:.3f} | {pair} | {row['recoveries']:.2f} | {row['steps']:.0f} |")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report | {"episodes": episodes}, indent=1))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
