"""``lerobot-bgr benchmark``: demos -> lerobot-train (base + value) -> the paper's four methods on matched
seeds -> ``results.json``, a markdown table and figures.

Tasks: ``bgr_point`` (PointGoals, no simulator), ``bgr_caddy`` (CaddyGrasp) and ``bgr_objectlift``
(SimObjectLift). Each task's horizon is the paper's (policy steps; recovery excluded) unless a preset says
otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from lerobot_policy_bgr.benchmark_presets import METHODS, PRESETS, Preset
from lerobot_policy_bgr.factory import make_bgr_policy, make_env_fn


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
    parser.add_argument("--eval-seed", type=int, default=100_000, help="first matched start-state seed")
    parser.add_argument(
        "--calibration-seed",
        type=int,
        default=200_000,
        help="first start-state seed of the base rollouts that calibrate progress_ratio (train variant)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="evaluation processes (each runs whole method x model jobs; results do not depend on it)",
    )


# one DataLoader worker when there is a spare core: LeRobotDataset's delta-timestamp queries cost about as much
# as a diffusion update on CPU (data_s 0.25 s vs updt_s 0.23 s per batch of 64), so they overlap
_TRAIN_WORKERS = 1 if (os.cpu_count() or 1) > 1 else 0


def log_line(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _checkpoint(train_dir: Path) -> Path:
    """Where lerobot-train leaves the final ``pretrained_model`` of a run in ``train_dir``."""
    return train_dir / "checkpoints" / "last" / "pretrained_model"


def model_dir(out: Path, env_type: str, seed: int) -> Path:
    """A benchmark run's training directory for one task and model seed (``base/`` and ``value/`` inside)."""
    return out / "models" / env_type / f"seed{seed}"


def trained_checkpoints(out: Path, env_type: str, seed: int) -> tuple[Path, Path]:
    """The (base, value) checkpoints a finished benchmark run in ``out`` trained for one task and model seed."""
    mdir = model_dir(out, env_type, seed)
    return _checkpoint(mdir / "base"), _checkpoint(mdir / "value")


def train_policy(
    policy_type: str, data: Path, out: Path, steps: int, seed: int, extra: tuple[str, ...], batch_size: int = 64
) -> Path:
    ckpt = _checkpoint(out)
    if ckpt.is_dir():
        log_line(f"reusing {ckpt}")
        return ckpt
    if out.exists():  # a run that died before its last checkpoint: lerobot-train refuses an existing dir
        import shutil

        shutil.rmtree(out)
    cmd = [
        sys.executable,
        "-m",
        "lerobot.scripts.lerobot_train",
        f"--policy.type={policy_type}",
        f"--dataset.repo_id=local/{data.name}",
        f"--dataset.root={data}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--output_dir={out}",
        f"--steps={steps}",
        f"--batch_size={batch_size}",
        f"--num_workers={_TRAIN_WORKERS}",
        f"--log_freq={max(1, steps // 5)}",
        f"--save_freq={steps}",
        "--env_eval_freq=0",
        "--wandb.enable=false",
        f"--seed={seed}",
        *extra,
    ]
    if policy_type == "diffusion":
        cmd += ["--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true"]
    log_path = out.with_name(out.name + ".log")
    log_line(f"lerobot-train {policy_type} ({steps} steps, seed {seed}) -> {out} (log: {log_path})")
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.PIPE, text=True, env=os.environ | {"OMP_NUM_THREADS": "1"}
        )
        for line in proc.stderr:  # lerobot logs to stderr; echo its periodic step lines as progress
            log.write(line)
            if " step:" in line:
                log_line(f"  {policy_type} seed {seed}: {line.strip().split(' step:', 1)[1][:90]}")
        proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"lerobot-train {policy_type} failed; see {log_path}:\n{log_path.read_text()[-4000:]}")
    return ckpt


def preset_obs(preset: Preset) -> dict:
    """What the preset's policies see, as :mod:`lerobot_policy_bgr.factory` keywords."""
    return {"obs_type": preset.obs_type, "image_size": preset.image_size}


@dataclass(frozen=True)
class EvalJob:
    """One method of one model on one variant: the unit the evaluation workers share out."""

    env_type: str
    variant: str
    method: str
    seed: int
    base: Path
    value: Path
    preset: Preset
    eval_seeds: list[int]
    horizon: int
    overrides: dict = field(default_factory=dict)  # BGRConfig fields, e.g. the calibrated progress_ratio
    part: int = 0  # tells apart jobs that split one evaluation's seeds

    @property
    def key(self) -> tuple[str, str, int, int]:
        return self.variant, self.method, self.seed, self.part

    def __call__(self, progress=None) -> tuple[list, list | None]:
        """Outcomes, and for ``bgr`` the last batch's telemetry (the delta-value trace figure); with
        ``record_values`` in ``overrides``, every episode's value distributions and the monitor's settings
        instead (calibration)."""
        import torch

        from lerobot_policy_bgr.evaluate import evaluate

        torch.set_num_threads(1)
        torch.manual_seed(self.seed)  # per job, so a job's result does not depend on which worker ran it
        with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints one line per weights file loaded
            policy, pre, post = make_bgr_policy(
                self.env_type, self.variant, self.base, self.value, self.method, self.preset.bgr_args,
                self.overrides, **preset_obs(self.preset),
            )  # fmt: skip
        values = [] if self.overrides.get("record_values") else None
        outcomes = evaluate(
            policy,
            pre,
            post,
            make_env_fn(self.env_type, self.variant, **preset_obs(self.preset)),
            self.eval_seeds,
            horizon=self.horizon,
            batch_size=self.preset.batch_size,
            desc=f"{self.env_type}/{self.variant} {self.method} model {self.seed}",
            progress=progress,
            value_traces=values,
        )
        if values is not None:
            return outcomes, (values, policy.monitor_kwargs())
        trace = None
        if self.method == "bgr":
            # the last batch's records, cut where each episode ended (finished envs keep stepping)
            last_batch = len(self.eval_seeds) % self.preset.batch_size or self.preset.batch_size
            ends = [o.steps for o in outcomes[-last_batch:]]
            trace = [r.to_dict() for r in policy.telemetry if r.step < ends[r.env_index]]
        return outcomes, trace


def _job_in_worker(job: EvalJob, queue) -> tuple[list, list[dict] | None]:
    return job(progress=queue.put)


def run_jobs(jobs: list[EvalJob], workers: int) -> dict[tuple[str, str, int, int], tuple[list, list | None]]:
    """Run the evaluation jobs, ``workers`` processes at a time, under one progress bar over all episodes."""
    from tqdm import tqdm

    total = sum(len(j.eval_seeds) for j in jobs)
    label = f"{jobs[0].env_type}: {len(jobs)} evaluations"
    if workers <= 1:
        with tqdm(total=total, desc=label) as bar:
            return {j.key: j(progress=bar.update) for j in jobs}
    import multiprocessing as mp
    import queue as queue_mod
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")  # robosuite's GL contexts and torch do not survive fork
    # longest first (BGR samples N chunks and recovers), so the workers finish together
    order = sorted(jobs, key=lambda j: METHODS.index(j.method), reverse=True)
    results = {}
    with ctx.Manager() as manager, ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        q = manager.Queue()
        futures = {pool.submit(_job_in_worker, j, q): j for j in order}
        with tqdm(total=total, desc=label) as bar:
            pending = set(futures)
            while pending:
                try:
                    bar.update(q.get(timeout=1.0))
                except queue_mod.Empty:
                    pass
                for f in [f for f in pending if f.done()]:
                    pending.discard(f)
                    j = futures[f]
                    results[j.key] = f.result()  # re-raises a worker's error here
            while not q.empty():
                bar.update(q.get())
    return results


def _calibrate(env_type: str, models: dict, preset: Preset, first_seed: int, horizon: int, workers: int) -> dict:
    """Per model seed: ``progress_ratio`` from successful base rollouts on ``train`` (lerobot_bgr.calibration).

    The rollouts use their own start states (``first_seed`` on), not the evaluation's. Where no base rollout
    succeeds there is nothing to calibrate on and the paper's ratio (1) stays, with the reason recorded.
    """
    from lerobot_policy_bgr.calibrate import calibration_record

    seeds = list(range(first_seed, first_seed + preset.calibration_episodes))
    half = (len(seeds) + 1) // 2  # two jobs per model, so both workers help with one model seed
    parts = [p for p in (seeds[:half], seeds[half:]) if p]
    jobs = [
        EvalJob(env_type, "train", "base", seed, *models[seed], preset, part, horizon, {"record_values": True}, i)
        for seed in preset.model_seeds
        for i, part in enumerate(parts)
    ]
    done = run_jobs(jobs, workers)
    out = {}
    for seed in models:
        outcomes, traces = [], []
        for i in range(len(parts)):
            o, (t, monitor) = done[("train", "base", seed, i)]  # monitor: as bgr will run it on this model
            outcomes += o
            traces += t
        record = calibration_record(outcomes, traces, monitor)
        log_line(
            f"{env_type} model {seed}: progress_ratio {record['progress_ratio']:.3f}, set by {record['n_used']} of "
            f"{record['n_rollouts']} successful base rollouts on train ({len(seeds)} tried)"
        )
        out[seed] = record
    return out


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
    return benchmark(
        select_tasks(PRESETS[args.preset], getattr(args, "tasks", None)),
        args.output,
        preset_name=args.preset,
        data_root=args.data_root,
        eval_seed=args.eval_seed,
        calibration_seed=args.calibration_seed,
        workers=args.workers,
    )


METRICS = (
    "success",
    "time_to_success",
    "time_to_success_with_recovery",
    "recoveries",
    "detection_delay",
    "unflagged_triggers",
)


def collect_demos(preset: Preset, env_type: str, data_root: Path) -> Path:
    """The preset's expert demos of ``env_type``/train under ``data_root`` (reused when already collected)."""
    from lerobot_bgr_envs.collect import CollectRequest, collect

    demos = preset.num_demos(env_type)
    data = data_root / f"{env_type}_train_{demos}_{preset.obs_type}"
    log_line(f"demos: {demos} expert episodes of {env_type}/train -> {data}")
    collect(
        CollectRequest(
            env=env_type,
            episodes=demos,
            root=data,
            repo_id=f"local/{data.name}",
            obs_type=preset.obs_type,
            image_size=preset.image_size,
            workers=2,
            videos=preset.obs_type != "state",
        )
    )
    return data


def train_models(preset: Preset, env_type: str, data: Path, out: Path) -> dict[int, tuple[Path, Path]]:
    """``{model seed: (base checkpoint, value checkpoint)}``, trained with ``lerobot-train`` on ``data``."""
    models = {}
    for seed in preset.model_seeds:
        mdir = model_dir(out, env_type, seed)
        base_steps, batch = preset.num_base_steps(env_type), preset.train_batch_size
        models[seed] = (
            train_policy("diffusion", data, mdir / "base", base_steps, seed, preset.base_args, batch),
            train_policy("bgr_value", data, mdir / "value", preset.value_steps, seed, preset.value_args, batch),
        )
    return models


def benchmark(
    preset: Preset,
    out: Path,
    *,
    preset_name: str = "custom",
    data_root: Path | None = None,
    eval_seed: int = 100_000,
    calibration_seed: int = 200_000,
    workers: int = 1,
) -> dict:
    """Demos -> base and value head -> calibration -> the four methods on matched start states, for every task
    of ``preset``; writes ``results.json``, ``results.md`` and figures to ``out`` after each task."""
    import torch

    from lerobot_policy_bgr.benchmark_report import write_report
    from lerobot_policy_bgr.evaluate import summarize

    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    results: dict = {
        "preset": preset_name,
        **{m: {} for m in METRICS},
        "episodes": {},
        "config": {k: str(v) for k, v in vars(preset).items()},
    }
    traces = {}
    for env_type, variants in preset.tasks.items():
        horizon = preset.horizon_of(env_type)
        data = collect_demos(preset, env_type, data_root or out / "data")
        models = train_models(preset, env_type, data, out)
        ratio = {seed: {} for seed in preset.model_seeds}
        if preset.calibration_episodes:
            cal = _calibrate(env_type, models, preset, calibration_seed, horizon, workers)
            results.setdefault("calibration", {})[env_type] = cal
            ratio = {seed: {"progress_ratio": c["progress_ratio"]} for seed, c in cal.items()}
        eval_seeds = list(range(eval_seed, eval_seed + preset.episodes))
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
            )
            for variant in variants
            for method in METHODS
            for seed in preset.model_seeds
        ]
        done = run_jobs(jobs, workers)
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
            lengths = json.loads((data / "meta" / "info.json").read_text())
            results.setdefault("expert_mean_length", {})[env_type] = lengths["total_frames"] / lengths["total_episodes"]
        results["wall_s"] = round(time.time() - t0, 1)
        write_report(results, traces, out)  # after each task: a long run shows (and keeps) what it has so far
        log_line(f"{env_type} done; results so far in {out / 'results.md'}")
    results["wall_s"] = round(time.time() - t0, 1)
    write_report(results, traces, out)
    log_line(f"wrote {out / 'results.json'}, {out / 'results.md'} and figures in {time.time() - t0:.0f} s")
    return results
