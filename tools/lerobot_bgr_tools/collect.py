"""``lerobot-bgr collect``: scripted-expert demos into a LeRobotDataset v3, in parallel, resumable.

Every candidate episode has a deterministic seed (``--seed + i``). A worker runs the expert on one seed; a
successful, fast-enough demo is written as its own small finalised dataset ("shard") next to the output root,
and the attempt is logged. Killed at any point, a rerun skips every logged seed and keeps every finished shard
(LeRobot writes episode metadata and parquet footers only on ``finalize``, so a dataset that is killed while
open cannot be resumed; one shard per episode makes each finished demo durable). When enough demos exist, the
first ``--episodes`` kept seeds, in seed order, are aggregated into ``--root`` with LeRobot's
``aggregate_datasets``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import shutil
import signal
import tempfile
from concurrent.futures import as_completed
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from lerobot_bgr_envs.entry_points import load_object
from lerobot_bgr_envs.tasks import TASKS
from lerobot_bgr_tools.env_options import check_env_options, parse_env_options
from lerobot_bgr_tools.workers import spawn_pool

# env name -> (make_env(task, obs_type, image_size), make_expert(env, rng), max_steps, max_length)
EXPERTS = {k: (t.make_env, t.expert, t.max_demo_steps, t.max_demo_length) for k, t in TASKS.items()}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", required=True, choices=sorted(EXPERTS), help="env type")
    parser.add_argument("--task", default="train", help="task variant (demos come from train variants)")
    parser.add_argument("--episodes", type=int, required=True, help="demos to keep")
    parser.add_argument("--root", type=Path, required=True, help="output dataset directory")
    parser.add_argument("--repo-id", required=True, help="dataset repo id (any name when not pushing)")
    parser.add_argument("--obs-type", default="state", help="state / pixels_state (env-dependent)")
    parser.add_argument("--image-size", type=int, default=84)
    parser.add_argument(
        "--control",
        default="ee",
        choices=["ee", "joint"],
        help="Franka tasks: joint = demos for a joint-position policy (joint states, actions = joints reached)",
    )
    parser.add_argument(
        "--env-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a keyword of the task's env constructor, repeatable (e.g. reset_posture=settled for bgr_so101)",
    )
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0, help="first candidate seed")
    parser.add_argument("--no-videos", action="store_true", help="store camera frames as images, not video")
    parser.add_argument("--push-to-hub", action="store_true", help="push the finished dataset to the hub")
    parser.add_argument("--keep-shards", action="store_true", help="keep the per-episode shards afterwards")


@dataclass(frozen=True)
class CollectRequest:
    """One collection, as ``lerobot-bgr collect``'s flags give it (``videos`` is ``not --no-videos``)."""

    env: str  # env type (a key of the task registry)
    episodes: int  # demos to keep
    root: Path  # output dataset directory
    repo_id: str  # dataset repo id (any name when not pushing)
    task: str = "train"  # task variant
    obs_type: str = "state"  # state / pixels_state (env-dependent)
    image_size: int = 84
    control: str = "ee"  # Franka tasks: "joint" relabels demos for a joint-position policy
    env_options: dict = field(default_factory=dict)  # the task's own env keywords (--env-option), as strings
    workers: int = 1
    seed: int = 0  # first candidate seed
    videos: bool = True  # camera frames as video (else images)
    push_to_hub: bool = False
    keep_shards: bool = False


@dataclass(frozen=True)
class Job:
    env: str
    task: str
    obs_type: str
    image_size: int
    control: str
    env_options: tuple[tuple[str, str], ...]
    use_videos: bool
    repo_id: str
    shards: str
    seed: int


def shard_dir(shards: Path, seed: int) -> Path:
    return shards / f"seed-{seed:09d}"


_WORKER_ENVS: dict[tuple, object] = {}


def run_job(job: Job) -> tuple[int, bool, int]:
    """One expert episode; writes its shard if kept. Returns (seed, kept, length)."""
    from lerobot_bgr_envs.recording import record_demos

    quiet_datasets()

    make_env, make_expert = (load_object(s) for s in EXPERTS[job.env][:2])
    max_steps, max_length = EXPERTS[job.env][2:]
    out = shard_dir(Path(job.shards), job.seed)
    if out.exists():
        shutil.rmtree(out)  # a shard that was being written when the last run died
    key = (job.env, job.task, job.obs_type, job.image_size, job.control, job.env_options)
    if key not in _WORKER_ENVS:  # one env per worker process: a robosuite build costs 2-5 s, an episode ~1 s
        extra = {"control": job.control} if job.control != "ee" else {}
        _WORKER_ENVS[key] = make_env(job.task, job.obs_type, job.image_size, **extra, **dict(job.env_options))
    ds, res = record_demos(
        lambda: _WORKER_ENVS[key],
        make_expert,
        out,
        job.repo_id,
        [job.seed],
        max_steps=max_steps,
        max_length=max_length,
        use_videos=job.use_videos,
        progress=False,
        close_env=False,
    )
    kept = bool(res["kept"])
    length = int(ds.meta.total_frames) if kept else 0
    if not kept:
        shutil.rmtree(out, ignore_errors=True)
    return job.seed, kept, length


def quiet_datasets() -> None:
    """HF ``datasets`` draws a ``Map:`` bar for every episode LeRobot saves (twice per demo, interleaved across
    workers with the collection's own bar); the collection bar says the same, so those are switched off."""
    import datasets

    datasets.disable_progress_bars()


def _read_log(path: Path) -> dict[int, dict]:
    if not path.exists():
        return {}
    out = {}
    for line in path.read_text().splitlines():
        if line.strip():
            rec = json.loads(line)
            out[int(rec["seed"])] = rec
    return out


OPTION_KEYS = ("env", "task", "obs_type", "image_size", "control", "env_options", "seed", "repo_id", "use_videos")
# what a manifest made before an option existed holds for it
OPTION_DEFAULTS = {"env_options": {}}


def _options(req: CollectRequest) -> dict:
    """What makes two collections the same dataset (``episodes`` may grow; ``workers`` does not matter)."""
    return {
        "env": req.env,
        "task": req.task,
        "obs_type": req.obs_type,
        "image_size": req.image_size,
        "control": req.control,
        "env_options": dict(sorted(req.env_options.items())),
        "seed": req.seed,
        "repo_id": req.repo_id,
        "use_videos": req.videos,
    }


def _differences(saved: dict, wanted: dict) -> list[str]:
    """The options that differ (older manifests hold fewer: an option made since reads as its default, others
    are not compared)."""
    saved = {**OPTION_DEFAULTS, **saved}
    return [
        f"--{k.replace('_', '-')}: {saved[k]!r} there, {wanted[k]!r} now"
        for k in OPTION_KEYS
        if k in saved and saved[k] != wanted[k]
    ]


def _check_root(root: Path, shards: Path, options: dict) -> dict | None:
    """Refuse, before the first episode, a --root that cannot become this collection; return its finished
    manifest where it already is one."""
    if root.exists() and not root.is_dir():
        raise SystemExit(f"--root {root} is a file; give a directory (it is created if missing)")
    manifest_path = root / "meta" / "bgr_collect.json"
    if manifest_path.exists():
        manifest = json.loads(manifest_path.read_text())
        diff = _differences(manifest, options)
        if diff:
            raise SystemExit(
                f"{root} holds a collection made with other options ({'; '.join(diff)}); choose another --root"
            )
        return manifest
    if root.exists() and any(root.iterdir()) and not (shards / "options.json").exists():
        raise SystemExit(
            f"{root} exists, is not empty and is not a collection of ours; remove it or choose another --root"
        )
    if (shards / "options.json").exists():
        diff = _differences(json.loads((shards / "options.json").read_text()), options)
        if diff:
            raise SystemExit(
                f"{shards} holds an unfinished collection made with other options ({'; '.join(diff)}); rerun with "
                f"those options, or remove it"
            )
    # the dataset goes into --root and the shards next to it: both places must take files
    for where in (root, shards):
        parent = where if where.exists() else next(p for p in where.parents if p.exists())
        if not is_writable(parent):
            what = "shards" if where == shards else "dataset"
            raise SystemExit(f"--root {root}: {parent} is not writable (the {what} go there)")
    return None


def is_writable(directory: Path) -> bool:
    """Whether a file can be created in ``directory``: a real probe, since ``os.access`` says yes to root on a
    read-only mount's permission bits and knows nothing of quotas or a full disk."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".bgr-write-probe-", dir=directory)
    except OSError:
        return False
    os.close(fd)
    os.unlink(probe)
    return True


def _stop(pool, futures: list, log: dict, record) -> None:
    """After Ctrl-C: drop the episodes not started, let those a worker holds finish and log them (a second
    Ctrl-C stops waiting for them: they are redone on the rerun)."""
    try:
        pool.shutdown(wait=True, cancel_futures=True)
    except KeyboardInterrupt:
        pool.shutdown(wait=False, cancel_futures=True)
        return
    for f in futures:
        if f.done() and not f.cancelled() and f.exception() is None and f.result()[0] not in log:
            record(*f.result())


def _aggregate(req: CollectRequest, root: Path, shards: Path, options: dict, kept: list, log: dict, aggregate):
    """The first ``req.episodes`` kept seeds' shards into ``root`` (LeRobot's ``aggregate``), then the manifest;
    the shards are removed unless kept. Returns the manifest."""
    chosen = sorted(s for s in kept if s >= req.seed)[: req.episodes]
    rejected = sorted(s for s, r in log.items() if not r["kept"] and s <= chosen[-1])
    if root.exists():  # empty, or left by an interrupted aggregation (the shards are all still there)
        shutil.rmtree(root)
    print(f"aggregating {len(chosen)} demos into {root} ({len(rejected)} rejected attempts)")
    aggregate(
        repo_ids=[req.repo_id] * len(chosen),
        aggr_repo_id=req.repo_id,
        roots=[shard_dir(shards, s) for s in chosen],
        aggr_root=root,
    )
    manifest = {**options, "episodes": len(chosen), "seeds": chosen, "rejected_seeds": rejected}
    # written last: a root without it is an unfinished aggregation, redone by the next run
    (root / "meta" / "bgr_collect.json").write_text(json.dumps(manifest, indent=2))
    if not req.keep_shards:
        shutil.rmtree(shards)
    return manifest


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C to the parent, which stops them after their current episode."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run(args: argparse.Namespace) -> dict:
    """``lerobot-bgr collect``: the parsed flags as a :class:`CollectRequest`."""
    return collect(
        CollectRequest(
            env=args.env,
            episodes=args.episodes,
            root=args.root,
            repo_id=args.repo_id,
            task=args.task,
            obs_type=args.obs_type,
            image_size=args.image_size,
            control=args.control,
            env_options=parse_env_options(args.env_option),
            workers=args.workers,
            seed=args.seed,
            videos=not args.no_videos,
            push_to_hub=args.push_to_hub,
            keep_shards=args.keep_shards,
        )
    )


def collect(req: CollectRequest) -> dict:
    """Collect ``req.episodes`` kept expert demos into a LeRobotDataset at ``req.root``; returns its manifest.

    Resumable: each episode is a shard under ``<root>.shards`` logged as it finishes; a rerun with the same
    options continues, one with other options is refused, naming the difference.
    """
    if req.episodes < 1 or req.workers < 1:
        raise SystemExit("--episodes and --workers must be >= 1")
    if not req.root.name or req.root.name == "..":
        raise SystemExit(
            f"--root {req.root} names no folder of its own (the shards go next to it): give the dataset's folder, "
            f"e.g. --root data/{req.env}"
        )
    env_cls = load_object(TASKS[req.env].env_class)  # its variants: the class's TASKS, or its module's
    variants = getattr(env_cls, "TASKS", None) or getattr(importlib.import_module(env_cls.__module__), "TASKS", None)
    if variants is not None and req.task not in variants:
        raise SystemExit(f"--task {req.task!r} is not a variant of {req.env} (it has: {', '.join(variants)})")
    check_env_options(req.env, req.env_options)
    quiet_datasets()
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.aggregate import aggregate_datasets

    root: Path = req.root
    shards = root.with_name(root.name + ".shards")
    options = _options(req)
    manifest = _check_root(root, shards, options)
    if manifest is not None:
        if manifest["episodes"] >= req.episodes:
            print(f"{root} already holds {manifest['episodes']} {req.env}/{req.task} demos; nothing to do")
            return manifest
        raise SystemExit(
            f"{root} holds {manifest['episodes']} demos, fewer than --episodes {req.episodes}: collect into another "
            f"--root (a finished dataset is not extended)"
        )
    shards.mkdir(parents=True, exist_ok=True)
    (shards / "options.json").write_text(json.dumps(options, indent=2))
    log_path = shards / "attempts.jsonl"
    log = _read_log(log_path)
    # a logged kept seed whose shard vanished (or was never finalised) is simply redone
    log = {s: r for s, r in log.items() if not r["kept"] or (shard_dir(shards, s) / "meta" / "episodes").exists()}
    kept = sorted(s for s, r in log.items() if r["kept"])
    bar = tqdm(total=req.episodes, initial=min(len(kept), req.episodes), desc=f"{req.env}/{req.task} demos")
    next_seed = req.seed
    job_args = dict(
        env=req.env,
        task=req.task,
        obs_type=req.obs_type,
        image_size=req.image_size,
        control=req.control,
        env_options=tuple(sorted(req.env_options.items())),
        use_videos=req.videos,
        repo_id=req.repo_id,
        shards=str(shards),
    )
    # not multiprocessing.Pool: its daemonic workers may not start the processes LeRobot encodes videos with
    # spawned (LeRobot's encoders and robosuite's GL do not survive fork) and gone with this process if it is killed
    pool = spawn_pool(req.workers, initializer=_ignore_sigint)
    futures = []
    log_file = open(log_path, "a")  # closed below, also on Ctrl-C

    def record(seed: int, ok: bool, length: int) -> None:
        log[seed] = {"seed": seed, "kept": ok, "length": length}
        log_file.write(json.dumps(log[seed]) + "\n")
        log_file.flush()
        if ok:
            kept.append(seed)
            bar.update(1)

    # one Ctrl-C path for the whole run (the episode loop, the pool's shutdown, the aggregation): nothing finished
    # is lost (every kept episode is a shard, the manifest is written last), and the same command resumes
    try:
        while len([s for s in kept if s >= req.seed]) < req.episodes:
            missing = req.episodes - len([s for s in kept if s >= req.seed])
            batch = []
            while len(batch) < max(missing, req.workers):
                if next_seed not in log:
                    batch.append(Job(seed=next_seed, **job_args))
                next_seed += 1
            futures = [pool.submit(run_job, job) for job in batch]
            for done in as_completed(futures):
                record(*done.result())
        log_file.close()
        pool.shutdown()
        bar.close()
        manifest = _aggregate(req, root, shards, options, kept, log, aggregate_datasets)
    except KeyboardInterrupt:
        _stop(pool, futures, log, record)
        log_file.close()
        bar.close()
        done = len([s for s in kept if s >= req.seed])
        raise SystemExit(
            f"stopped; rerun the same command to resume ({done} of {req.episodes} demos are kept in {shards})"
        ) from None
    if req.push_to_hub:
        LeRobotDataset(req.repo_id, root=root).push_to_hub()
    return manifest
