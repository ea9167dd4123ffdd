"""Evaluation jobs: one method of one model on one env variant and a list of start states, and the executors that
run them under one progress bar (results do not depend on how many workers ran them, nor where): a local pool of
spawned processes (the default), or a Ray cluster (``--executor ray``, the ``ray`` extra)."""

from __future__ import annotations

import argparse
import contextlib
import io
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_bgr_tools.benchmark_presets import METHODS, Preset
from lerobot_bgr_tools.factory import make_bgr_policy, make_env_fn
from lerobot_bgr_tools.job_cache import JobCache


def preset_obs(preset: Preset) -> dict:
    """What the preset's policies see, as :mod:`lerobot_bgr_tools.factory` keywords."""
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
    common_noise: bool = False  # each episode its own seeded noise stream (evaluate's common_noise)
    # EnvConfig fields beyond the variant, e.g. SimObjectLift's ``objects`` (select-adversarial's pick)
    env_fields: dict = field(default_factory=dict)

    @property
    def all_env_fields(self) -> dict:
        """The preset's env options for this env type, then this job's own fields."""
        return self.preset.env_options_of(self.env_type) | self.env_fields

    @property
    def key(self) -> tuple[str, str, int, int]:
        return self.variant, self.method, self.seed, self.part

    def __call__(self, progress=None) -> tuple[list, list | None]:
        """Outcomes, and for ``bgr`` the last batch's telemetry (the delta-value trace figure); with
        ``record_values`` in ``overrides``, every episode's value distributions, the monitor's settings and
        each episode's judged steps (None under the paper's ``judge`` rule: every step) instead (calibration)."""
        import torch

        from lerobot_bgr_tools.evaluate import evaluate

        torch.set_num_threads(1)
        torch.manual_seed(self.seed)  # per job, so a job's result does not depend on which worker ran it
        with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints one line per weights file loaded
            policy, pre, post = make_bgr_policy(
                self.env_type, self.variant, self.base, self.value, self.method, self.preset.bgr_args,
                self.overrides, **preset_obs(self.preset),
            )  # fmt: skip
        values = [] if self.overrides.get("record_values") else None
        signals = [] if values is not None else None
        outcomes = evaluate(
            policy,
            pre,
            post,
            make_env_fn(self.env_type, self.variant, **preset_obs(self.preset), **self.all_env_fields),
            self.eval_seeds,
            horizon=self.horizon,
            batch_size=self.preset.batch_size,
            desc=f"{self.env_type}/{self.variant} {self.method} model {self.seed}",
            progress=progress,
            value_traces=values,
            attempt_traces=signals,
            common_noise=self.common_noise,
        )
        if values is not None:
            return outcomes, (values, policy.monitor_kwargs(), [policy.judged_steps(g, lag) for g, lag in signals])
        trace = None
        if self.method == "bgr":
            # the last batch's records, cut where each episode ended (finished envs keep stepping)
            last_batch = len(self.eval_seeds) % self.preset.batch_size or self.preset.batch_size
            ends = [o.steps for o in outcomes[-last_batch:]]
            trace = [r.to_dict() for r in policy.telemetry if r.step < ends[r.env_index]]
        return outcomes, trace


_progress_queue = None  # set in each worker by the pool's initializer


def _set_progress_queue(queue) -> None:
    global _progress_queue
    _progress_queue = queue


def _job_in_worker(job: EvalJob) -> tuple[list, list[dict] | None]:
    return job(progress=_progress_queue.put)


EXECUTORS = ("local", "ray")
# what a Ray worker needs from this process's environment (rendering backend, one thread per job)
RAY_ENV_VARS = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "OMP_NUM_THREADS", "HF_HUB_OFFLINE", "HF_LEROBOT_HOME")


def run_jobs_ray(
    jobs: list[EvalJob], workers: int, address: str | None = None, on_done: Callable | None = None
) -> dict:
    """The jobs as Ray tasks (one CPU each), on the cluster at ``address`` (None: a local one of ``workers``
    CPUs). Each worker gets this process's rendering and thread settings through Ray's runtime environment; the
    plugin must be installed where the workers run (it is, on a local cluster)."""
    import os

    try:
        import ray
    except ImportError:
        raise SystemExit("--executor ray needs Ray: pip install 'lerobot-bgr[ray]'") from None
    from tqdm import tqdm

    env_vars = {k: os.environ[k] for k in RAY_ENV_VARS if k in os.environ}
    env_vars.setdefault("OMP_NUM_THREADS", "1")
    started = not ray.is_initialized()
    if started:
        # a local Ray runs its workers at the local pool's priority: Ray's default (nice 15) starves them beside
        # any other job on the machine (the Ray test beside a training run and a benchmark: 1320 s, workers idle)
        local = {"num_cpus": workers, "_system_config": {"worker_niceness": 0}}
        kwargs = {"address": address} if address else local
        ray.init(runtime_env={"env_vars": env_vars}, include_dashboard=False, log_to_driver=False, **kwargs)
    try:
        run = ray.remote(num_cpus=1)(lambda job: job())
        order = sorted(jobs, key=lambda j: METHODS.index(j.method), reverse=True)  # longest first
        refs = {run.remote(j): j for j in order}
        results = {}
        with tqdm(total=sum(len(j.eval_seeds) for j in jobs), desc=f"{jobs[0].env_type}: {len(jobs)} on Ray") as bar:
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                j = refs[done[0]]
                results[j.key] = ray.get(done[0])  # re-raises a worker's error here
                if on_done is not None:
                    on_done(j, results[j.key])
                bar.update(len(j.eval_seeds))
        return results
    finally:
        if started:
            ray.shutdown()


def run_jobs(
    jobs: list[EvalJob],
    workers: int,
    executor: str = "local",
    address: str | None = None,
    on_done: Callable[[EvalJob, tuple], None] | None = None,
) -> dict[tuple[str, str, int, int], tuple[list, list | None]]:
    """Run the evaluation jobs, ``workers`` processes at a time, under one progress bar over all episodes;
    ``on_done(job, result)`` is called as each job finishes (e.g. to keep it: :mod:`lerobot_bgr_tools.job_cache`).

    The workers are spawned (robosuite's GL contexts and torch do not survive fork) and exit with this process,
    also when it is killed (:func:`lerobot_bgr_tools.workers.spawn_pool`). ``executor="ray"``: Ray tasks instead
    (:func:`run_jobs_ray`, ``address`` a cluster's)."""
    from tqdm import tqdm

    if executor not in EXECUTORS:
        raise ValueError(f"--executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    done = on_done or (lambda job, result: None)
    if executor == "ray":
        return run_jobs_ray(jobs, workers, address, done)
    total = sum(len(j.eval_seeds) for j in jobs)
    label = f"{jobs[0].env_type}: {len(jobs)} evaluations"
    if workers <= 1:
        results = {}
        with tqdm(total=total, desc=label) as bar:
            for j in jobs:
                results[j.key] = j(progress=bar.update)
                done(j, results[j.key])
        return results
    import multiprocessing as mp
    import queue as queue_mod

    from lerobot_bgr_tools.workers import spawn_pool

    # longest first (BGR samples N chunks and recovers), so the workers finish together
    order = sorted(jobs, key=lambda j: METHODS.index(j.method), reverse=True)
    results = {}
    q = mp.get_context("spawn").Queue()  # episodes done, from every worker (handed over when each starts)
    with spawn_pool(workers, _set_progress_queue, (q,)) as pool:
        futures = {pool.submit(_job_in_worker, j): j for j in order}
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
                    done(j, results[j.key])
            # a worker's last counts can still be in flight after its job returned (the queue's feeder thread
            # flushes them): wait for them, not for q.empty(), which can say "empty" before they land
            while bar.n < total:
                try:
                    bar.update(q.get(timeout=10.0))
                except queue_mod.Empty:
                    break
    return results


@dataclass(frozen=True)
class JobRunner:
    """Where the evaluation jobs run: ``workers`` local processes, or Ray (``executor="ray"``, ``address``);
    with a ``cache``, jobs an earlier run finished are taken from it and each new one is kept as it finishes."""

    workers: int = 1
    executor: str = "local"
    address: str | None = None
    cache: JobCache | None = None

    def __call__(self, jobs: list) -> dict:
        cached = {}
        if self.cache is not None:
            cached = {j.key: r for j in jobs if (r := self.cache.load(j)) is not None}
            if cached:
                print(f"{jobs[0].env_type}: {len(cached)} of {len(jobs)} evaluations reused from {self.cache.root} "
                      "(finished by an earlier run; --no-resume reruns them)", flush=True)  # fmt: skip
        todo = [j for j in jobs if j.key not in cached]
        if not todo:
            return cached
        store = self.cache.store if self.cache is not None else None
        return cached | run_jobs(todo, self.workers, self.executor, self.address, store)


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` -> ``(I, N)`` with ``0 <= I < N``, or an error naming the flag."""
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard takes I/N (e.g. 0/2), got {text!r}") from None
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"--shard I/N needs 0 <= I < N, got {text!r}")
    return i, n


def shard_seeds(seeds: list[int], batch_size: int, shard: tuple[int, int] | None) -> list[int]:
    """Shard ``I/N``'s start states: every N-th evaluation batch from batch I (all of them without a shard), so a
    sharded episode runs in the same batch, with the same neighbours, as in one run."""
    if shard is None:
        return list(seeds)
    i, n = shard
    batches = [seeds[b : b + batch_size] for b in range(0, len(seeds), batch_size)]
    return [s for batch in batches[i::n] for s in batch]
