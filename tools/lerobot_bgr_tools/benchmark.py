"""``lerobot-bgr benchmark``: demos -> lerobot-train (base + value) -> the paper's four methods on matched
seeds -> ``results.json``, a markdown table and figures.

Tasks: ``bgr_point`` (PointGoals, no simulator), ``bgr_caddy`` (CaddyGrasp) and ``bgr_objectlift``
(SimObjectLift). Each task's horizon is the paper's (policy steps; recovery excluded) unless a preset says
otherwise.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from lerobot_bgr_tools.benchmark_base import calibrate_models, expert_mean_length, gate_models
from lerobot_bgr_tools.benchmark_jobs import EvalJob, JobRunner, parse_shard, shard_seeds
from lerobot_bgr_tools.benchmark_presets import (
    METHODS,
    PRESETS,
    Preset,
    select_model_seeds,
    select_tasks,
    select_variants,
)
from lerobot_bgr_tools.benchmark_training import collect_demos, log_line, train_models
from lerobot_bgr_tools.job_cache import JobCache
from lerobot_bgr_tools.select_adversarial import read_selection


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", choices=sorted(PRESETS), default="smoke")
    parser.add_argument("--output", type=Path, required=True, help="working and results directory")
    parser.add_argument("--data-root", type=Path, default=None, help="reuse demo datasets under this directory")
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=None,
        metavar="ENV_TYPE",
        help="run only these of the preset's tasks (e.g. bgr_fetch); default: all of them",
    )
    parser.add_argument(
        "--train-only",
        action="store_true",
        help="collect the demos and train the models, then stop (a later run without it reuses them); training "
        "that was stopped resumes from its last checkpoint where the preset saves them",
    )
    parser.add_argument(
        "--gate-only",
        action="store_true",
        help="stop after the base-quality gate (demos, training, calibration, gate): is the base one BGR can help? "
        "results.json then holds the gate and the calibration, and no BGR number",
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        default=None,
        metavar="VARIANT",
        help="evaluate only these of each task's variants (e.g. train test); default: all of them. A later run "
        "into the same --output with more variants reuses these evaluations",
    )
    parser.add_argument(
        "--model-seeds",
        nargs="+",
        type=int,
        default=None,
        metavar="SEED",
        help="run only these of the preset's model seeds (e.g. 0); default: all of them",
    )
    parser.add_argument(
        "--common-noise",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="every episode draws its diffusion noise from its own stream seeded by its start state, so the methods "
        "act alike on a start state until bgr first triggers (common random numbers; default on; "
        "--no-common-noise: one stream per job, as before)",
    )
    parser.add_argument(
        "--block",
        choices=("development", "held-out"),
        default="development",
        help="what the evaluation's start states are for, recorded in results.json: a development block (tune on "
        "it) or a held-out block (reported once, after a committed plan)",
    )
    parser.add_argument("--eval-seed", type=int, default=100_000, help="first matched start-state seed")
    parser.add_argument(
        "--calibration-seed",
        type=int,
        default=200_000,
        help="first start-state seed of the base rollouts that calibrate progress_ratio (train variant)",
    )
    parser.add_argument(
        "--gate-seed",
        type=int,
        default=400_000,
        help="first start-state seed of the base rollouts that measure the base-quality gate (train and the "
        "perturbed variants; held out from the calibration's and the evaluation's)",
    )
    parser.add_argument(
        "--shard",
        type=parse_shard,
        default=None,
        metavar="I/N",
        help="evaluate only shard I of N (0-based) of the start states (common noise only), split by whole "
        "evaluation batches so that every episode runs as in one run; any scheduler can run the N shards, each "
        "with its own --output, and benchmarks/merge_results.py joins them (demos, training, calibration and "
        "gate are redone in each)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="evaluation processes (each runs whole method x model jobs; results do not depend on it)",
    )
    parser.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="where the evaluation jobs run: a local process pool (default) or Ray tasks (pip install "
        "'lerobot-bgr[ray]'; a local Ray of --workers CPUs unless --ray-address names a cluster)",
    )
    parser.add_argument("--ray-address", default=None, help="a Ray cluster's address (with --executor ray)")
    parser.add_argument(
        "--resume",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="reuse the evaluations an earlier run into the same --output finished (kept under <output>/jobs, "
        "matched on everything that decides their episodes, checkpoint contents included; the results record "
        "which were reused and at which commit they were made); --no-resume reruns every one",
    )
    parser.add_argument(
        "--adversarial-objects",
        type=Path,
        default=None,
        metavar="SELECTION_JSON",
        help="evaluate SimObjectLift's adversarial variant on the objects `lerobot-bgr select-adversarial` picked "
        "(its --out file) instead of the built-in split; the gate's adversarial rollouts use them too",
    )


def run(args: argparse.Namespace) -> dict:
    """``lerobot-bgr benchmark``: the parsed flags passed to :func:`benchmark`."""
    preset = select_tasks(PRESETS[args.preset], getattr(args, "tasks", None))
    preset = select_model_seeds(
        select_variants(preset, getattr(args, "variants", None)), getattr(args, "model_seeds", None)
    )
    return benchmark(
        preset,
        args.output,
        preset_name=args.preset,
        data_root=args.data_root,
        eval_seed=args.eval_seed,
        calibration_seed=args.calibration_seed,
        gate_seed=args.gate_seed,
        workers=args.workers,
        executor=getattr(args, "executor", "local"),
        ray_address=getattr(args, "ray_address", None),
        train_only=args.train_only,
        gate_only=getattr(args, "gate_only", False),
        common_noise=getattr(args, "common_noise", True),
        block=getattr(args, "block", "development"),
        shard=getattr(args, "shard", None),
        resume=getattr(args, "resume", True),
        adversarial_objects=getattr(args, "adversarial_objects", None),
    )


METRICS = (
    "success",
    "time_to_success",
    "time_to_success_with_recovery",
    "recoveries",
    "detection_delay",
    "unflagged_triggers",
)


def benchmark(
    preset: Preset,
    out: Path,
    *,
    preset_name: str = "custom",
    data_root: Path | None = None,
    eval_seed: int = 100_000,
    calibration_seed: int = 200_000,
    gate_seed: int = 400_000,
    workers: int = 1,
    executor: str = "local",
    ray_address: str | None = None,
    train_only: bool = False,
    gate_only: bool = False,
    common_noise: bool = True,
    block: str = "development",
    shard: tuple[int, int] | None = None,
    resume: bool = True,
    adversarial_objects: Path | None = None,
) -> dict:
    """Demos -> base and value head -> calibration -> the four methods on matched start states, for every task
    of ``preset``; writes ``results.json``, ``results.md`` and figures to ``out`` after each task.

    Every finished evaluation is kept under ``out/jobs`` (:mod:`lerobot_bgr_tools.job_cache`); with ``resume`` a
    rerun reuses those that match and runs the rest. ``adversarial_objects``: a ``select-adversarial`` file whose
    objects replace SimObjectLift's built-in adversarial split."""
    import torch

    from lerobot_bgr_tools.benchmark_report import write_gate, write_report
    from lerobot_bgr_tools.evaluate import summarize
    from lerobot_bgr_tools.provenance import provenance

    if shard is not None and not common_noise:
        raise SystemExit("--shard needs common noise (the default; not --no-common-noise): without it an episode's "
                         "noise depends on the episodes run before it in its job, so shards would not give one "
                         "run's episodes")  # fmt: skip
    if shard is not None and not shard_seeds(list(range(preset.episodes)), preset.batch_size, shard):
        raise SystemExit(f"--shard {shard[0]}/{shard[1]} holds none of the {preset.episodes} start states (batches "
                         f"of {preset.batch_size}): use fewer shards")  # fmt: skip
    if adversarial_objects and "adversarial" not in preset.tasks.get("bgr_objectlift", ()):
        raise SystemExit("--adversarial-objects: this run evaluates no bgr_objectlift adversarial variant "
                         f"(its tasks: {dict(preset.tasks)})")  # fmt: skip
    selection = read_selection(adversarial_objects, "--adversarial-objects") if adversarial_objects else None
    env_fields = {("bgr_objectlift", "adversarial"): {"objects": selection["selected"]}} if selection else {}
    torch.set_num_threads(1)
    cache = JobCache(out / "jobs") if resume else None
    runner = JobRunner(workers, executor, ray_address, cache)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    results: dict = {
        "preset": preset_name,
        **{m: {} for m in METRICS},
        "episodes": {},
        "config": {k: str(v) for k, v in vars(preset).items()},
        "provenance": provenance(
            preset_name,
            vars(preset),
            eval_seed,
            preset.episodes,
            block,
            common_noise=common_noise,
            gate_seed=gate_seed,
            calibration_seed=calibration_seed,
            adversarial_objects=selection,
            # the evaluations taken from an earlier run's out/jobs (filled in as they are found)
            resumed_jobs=cache.reused if cache is not None else [],
        ),  # fmt: skip
    }
    if shard is not None:
        results["shard"] = list(shard)
    traces = {}
    for env_type, variants in preset.tasks.items():
        horizon = preset.horizon_of(env_type)
        data = collect_demos(preset, env_type, data_root or out / "data")
        models = train_models(preset, env_type, data, out)
        if train_only:
            log_line(f"{env_type}: demos and models ready under {out / 'models' / env_type}")
            continue
        ratio = {seed: {} for seed in preset.model_seeds}
        if preset.calibration_episodes:
            cal = calibrate_models(env_type, models, preset, calibration_seed, horizon, runner)
            results.setdefault("calibration", {})[env_type] = cal
            ratio = {seed: {"progress_ratio": c["progress_ratio"]} for seed, c in cal.items()}
        if preset.gate_episodes:  # before any BGR number: is this a base BGR can help?
            gate = gate_models(env_type, variants, models, preset, gate_seed, horizon, runner, ratio, data, env_fields)
            results.setdefault("gate", {})[env_type] = gate
            below = [seed for seed, g in gate.items() if not g["passed"]]
            # every BGR number on this task carries the label (results.md and the figures show it)
            results.setdefault("gate_label", {})[env_type] = (
                f"base below the gate (model seeds {below})" if below else ""
            )
        if gate_only:
            results["wall_s"] = round(time.time() - t0, 1)
            write_gate(results, out)
            log_line(f"{env_type}: gate measured; wrote {out / 'results.json'} (no BGR evaluation: --gate-only)")
            continue
        eval_seeds = shard_seeds(list(range(eval_seed, eval_seed + preset.episodes)), preset.batch_size, shard)
        jobs = [
            EvalJob(
                env_type,
                variant,
                method,
                seed,
                *models[seed],
                preset,
                eval_seeds,
                horizon,
                ratio[seed] if method.startswith("bgr") else {},
                common_noise=common_noise,
                env_fields=env_fields.get((env_type, variant), {}),
            )
            for variant in variants
            for method in METHODS
            for seed in preset.model_seeds
        ]
        done = runner(jobs)
        for variant in variants:
            key = f"{env_type}/{variant}"
            for metric in METRICS:
                results[metric][key] = {}
            results["episodes"][key] = {}
            for method in METHODS:
                per_model = [done[(variant, method, seed, 0)][0] for seed in preset.model_seeds]
                if (trace := done[(variant, method, preset.model_seeds[0], 0)][1]) is not None:
                    traces[key] = trace
                summary = summarize(per_model, horizon)
                for metric, value in summary.items():
                    results[metric][key][method] = value
                results["episodes"][key][method] = [[o.to_dict() for o in m] for m in per_model]
                s = summary["success"]
                log_line(
                    f"{key:>16} {method:>11}: success {s['mean']:.2f} ± {s['std']:.2f} "
                    f"({s['n_episodes']} episodes, {s['n_models']} models)"
                )
        results.setdefault("expert_mean_length", {})[env_type] = expert_mean_length(data)
        results["wall_s"] = round(time.time() - t0, 1)
        write_report(results, traces, out)  # after each task: a long run shows (and keeps) what it has so far
        log_line(f"{env_type} done; results so far in {out / 'results.md'}")
    if train_only or gate_only:
        return results
    results["wall_s"] = round(time.time() - t0, 1)
    write_report(results, traces, out)
    log_line(f"wrote {out / 'results.json'}, {out / 'results.md'} and figures in {time.time() - t0:.0f} s")
    return results
