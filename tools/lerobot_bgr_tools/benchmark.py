"""``lerobot-bgr benchmark``: demos -> lerobot-train (base + value) -> the paper's four methods on matched
seeds -> ``results.json``, a markdown table and figures.

Tasks: ``bgr_point`` (PointGoals, no simulator), ``bgr_caddy`` (CaddyGrasp) and ``bgr_objectlift``
(SimObjectLift). Each task's horizon is the paper's (policy steps; recovery excluded) unless a preset says
otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

from lerobot_bgr_tools.benchmark_jobs import EvalJob, JobRunner, parse_shard, shard_seeds
from lerobot_bgr_tools.benchmark_presets import METHODS, PRESETS, Preset
from lerobot_bgr_tools.benchmark_training import collect_demos, log_line, train_models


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


def _calibrate(env_type: str, models: dict, preset: Preset, first_seed: int, horizon: int, runner: JobRunner) -> dict:
    """Per model seed: ``progress_ratio`` from successful base rollouts on ``train`` (lerobot_bgr.calibration).

    The rollouts use their own start states (``first_seed`` on), not the evaluation's. Where no base rollout
    succeeds there is nothing to calibrate on and the paper's ratio (1) stays, with the reason recorded.
    """
    seeds = list(range(first_seed, first_seed + preset.calibration_episodes))
    half = (len(seeds) + 1) // 2  # two jobs per model, so both workers help with one model seed
    parts = [p for p in (seeds[:half], seeds[half:]) if p]
    jobs = [
        EvalJob(env_type, "train", "base", seed, *models[seed], preset, part, horizon, {"record_values": True}, i)
        for seed in preset.model_seeds
        for i, part in enumerate(parts)
    ]
    done = runner(jobs)
    judge = preset.bgr_args.get("judge", "always")
    out = {}
    for seed in models:
        outcomes, traces, judged = [], [], []
        for i in range(len(parts)):
            o, (t, monitor, m) = done[("train", "base", seed, i)]  # monitor: as bgr will run it on this model
            outcomes += o
            traces += t
            judged += m
        record = benchmark_calibration(outcomes, traces, monitor, preset.calibration_target_rate, judged, judge)
        if "reason" in record:  # neither rule could set a ratio
            rule = f"the paper's: {record['reason']}"
        elif record.get("target_false_trigger_rate") is not None:
            rule = f"conformal, false-trigger rate <= {record['quantile']:.3f}"
        else:
            rule = "quantile-0 rule" + (f"; conformal refused: {c}" if (c := record.get("conformal_refused")) else "")
        log_line(
            f"{env_type} model {seed}: progress_ratio {record['progress_ratio']:.3f} ({rule}), from "
            f"{record['n_rollouts']} successful base rollouts on train ({len(seeds)} tried)"
        )
        out[seed] = record
    return out


def benchmark_calibration(
    outcomes, traces, monitor: dict, target_rate: float | None, judged=None, judge: str = "always"
) -> dict:
    """The benchmark's calibration record: the split-conformal ratio at ``target_rate`` where it can be
    certified, else the quantile-0 rule, with the conformal rule's reason kept under ``conformal_refused``.

    ``lerobot-bgr calibrate --target-false-trigger-rate`` refuses instead of falling back; the benchmark must
    run on, and the quantile-0 rule is the one it used before the conformal rule existed.
    """
    from lerobot_bgr_tools.calibrate import calibration_record

    rule = {"judged": judged, "judge": judge}  # the steps the preset's --policy.judge rule lets the monitor judge
    if target_rate is None:
        return calibration_record(outcomes, traces, monitor, **rule)
    record = calibration_record(outcomes, traces, monitor, target_rate=target_rate, **rule)
    if "reason" not in record:
        return record
    return calibration_record(outcomes, traces, monitor, **rule) | {"conformal_refused": record["reason"]}


def _gate(
    env_type: str,
    variants: tuple[str, ...],
    models: dict,
    preset: Preset,
    first_seed: int,
    horizon: int,
    runner: JobRunner,
    ratio: dict,
    data: Path,
) -> dict:
    """Per model seed and perturbed variant: the base-quality gate (:mod:`lerobot_bgr_tools.base_gate`) from
    bare-base rollouts on held-out start states of ``train`` and of that variant, with the monitor as bgr will run
    it (the calibrated ``progress_ratio`` in ``ratio``); ``"passed"`` per model seed: every variant's gate."""
    from lerobot_bgr_tools.base_gate import gate_metrics

    seeds = list(range(first_seed, first_seed + preset.gate_episodes))
    perturbed = [v for v in variants if v != "train"] or ["train"]
    rolled = ["train", *[v for v in perturbed if v != "train"]]
    jobs = [  # each episode its own noise stream: the gate does not depend on how its episodes were batched
        EvalJob(env_type, v, "base", seed, *models[seed], preset, seeds, horizon,
                {"record_values": True} | ratio[seed], common_noise=True)  # fmt: skip
        for seed in preset.model_seeds
        for v in rolled
    ]
    done = runner(jobs)
    demo_length = expert_mean_length(data)
    out = {}
    for seed in preset.model_seeds:
        train_o, (train_t, monitor, train_m) = done[("train", "base", seed, 0)]
        per = {}
        for v in perturbed:
            test_o, (test_t, _, test_m) = done[(v, "base", seed, 0)]
            per[v] = gate_metrics(
                train_o, train_t, test_o, test_t, monitor, expert_mean_length=demo_length,
                train_judged=train_m, test_judged=test_m,
            )  # fmt: skip
            g = per[v]
            log_line(
                f"{env_type} model {seed} gate ({v}): {'passed' if g['passed'] else 'FAILED'}; success "
                f"{g['success']:.2f}, single-attempt {g['single_attempt_success']:.2f}, successes cut "
                f"{_fmt(g['successes_cut'])}, failures caught {_fmt(g['failures_caught'])}"
                + ("" if g["passed"] else f" ({'; '.join(g['failed'])})")
            )
        out[seed] = {"variants": per, "passed": all(g["passed"] for g in per.values())}
    return out


def expert_mean_length(data: Path) -> float:
    """The mean demo length (frames per episode) of the dataset at ``data``."""
    info = json.loads((data / "meta" / "info.json").read_text())
    return info["total_frames"] / info["total_episodes"]


def _fmt(x: float | None) -> str:
    return "–" if x is None else f"{x:.2f}"


def select_model_seeds(preset: Preset, seeds: list[int] | None) -> Preset:
    """The preset restricted to model ``seeds``; a seed the preset lacks is an error."""
    if not seeds:
        return preset
    unknown = sorted(set(seeds) - set(preset.model_seeds))
    if unknown:
        raise SystemExit(f"--model-seeds: {unknown} not in this preset (it has: {list(preset.model_seeds)})")
    return replace(preset, model_seeds=tuple(s for s in preset.model_seeds if s in seeds))


def select_tasks(preset: Preset, tasks: list[str] | None) -> Preset:
    """The preset restricted to ``tasks`` (its own order kept); an env type the preset lacks is an error."""
    if not tasks:
        return preset
    unknown = sorted(set(tasks) - set(preset.tasks))
    if unknown:
        raise SystemExit(f"--tasks: {', '.join(unknown)} not in this preset (it has: {', '.join(preset.tasks)})")
    return replace(preset, tasks={t: v for t, v in preset.tasks.items() if t in tasks})


def run(args: argparse.Namespace) -> dict:
    """``lerobot-bgr benchmark``: the parsed flags passed to :func:`benchmark`."""
    preset = select_model_seeds(
        select_tasks(PRESETS[args.preset], getattr(args, "tasks", None)), getattr(args, "model_seeds", None)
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
) -> dict:
    """Demos -> base and value head -> calibration -> the four methods on matched start states, for every task
    of ``preset``; writes ``results.json``, ``results.md`` and figures to ``out`` after each task."""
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
    torch.set_num_threads(1)
    runner = JobRunner(workers, executor, ray_address)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    results: dict = {
        "preset": preset_name,
        **{m: {} for m in METRICS},
        "episodes": {},
        "config": {k: str(v) for k, v in vars(preset).items()},
        "provenance": provenance(
            preset_name, vars(preset), eval_seed, preset.episodes, block, common_noise=common_noise,
            gate_seed=gate_seed, calibration_seed=calibration_seed,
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
            cal = _calibrate(env_type, models, preset, calibration_seed, horizon, runner)
            results.setdefault("calibration", {})[env_type] = cal
            ratio = {seed: {"progress_ratio": c["progress_ratio"]} for seed, c in cal.items()}
        if preset.gate_episodes:  # before any BGR number: is this a base BGR can help?
            gate = _gate(env_type, variants, models, preset, gate_seed, horizon, runner, ratio, data)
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
