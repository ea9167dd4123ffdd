"""Finished evaluation jobs kept on disk, so that a stopped benchmark resumes without redoing them.

A benchmark run on a CPU is hours of evaluation jobs (one method of one model on one variant and its start
states). Each finished job's result is written under ``<output>/jobs/`` the moment it comes back; a rerun into the
same output reuses every job whose *fingerprint* matches and runs only the rest. The fingerprint is what decides
the job's episodes: its env, variant, method, model seed, start states, horizon, overrides, env fields, noise
rule, the preset's settings, and the *contents* of the base and value checkpoints (so a retrained model, or a
moved output folder, is handled right). It does not cover the code: every reused entry records the commit it was
made at, and the benchmark writes them into its results' provenance. ``--no-resume`` ignores the cache.

Entries are saved with ``torch.save`` and read back with ``weights_only=True`` (tensors and plain containers
only): a job folder handed over by someone else cannot run code on load.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from lerobot_bgr_tools.provenance import config_hash, git_commit

# bumped when what an entry holds changes; older entries are then not reused. 2: gripper closes counted with the
# grasp threshold derived from the demos' gripper span (1.0 before: wrong on SO-101's [0, 1] gripper)
FORMAT = 2
# Preset fields that say which jobs a run makes, not what any one job does (its start states are its own field)
RUN_SELECTION = ("tasks", "model_seeds", "episodes")
IN_ENV_FIELDS = ("env_options",)  # preset fields the fingerprint reads through the job's env fields


_DIGESTS: dict = {}  # this process's file digests, by path, size and modification time


def file_digest(path: Path) -> str:
    """sha256 of a file's bytes (remembered per path, size and modification time)."""
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _DIGESTS:
        h = hashlib.sha256()
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        _DIGESTS[key] = h.hexdigest()
    return _DIGESTS[key]


def checkpoint_digest(pretrained: Path) -> str:
    """One digest over a ``pretrained_model`` folder's files (weights, config, processors), by name."""
    pretrained = Path(pretrained)
    files = sorted(p for p in pretrained.rglob("*") if p.is_file())
    if not files:
        raise FileNotFoundError(f"no checkpoint files under {pretrained}")
    text = json.dumps([[str(p.relative_to(pretrained)), file_digest(p)] for p in files])
    return hashlib.sha256(text.encode()).hexdigest()


def job_fingerprint(job) -> str:
    """What decides an :class:`~lerobot_bgr_tools.benchmark_jobs.EvalJob`'s episodes, as a hex digest."""
    described = {
        "format": FORMAT,
        "env_type": job.env_type,
        "variant": job.variant,
        "method": job.method,
        "model_seed": job.seed,
        "part": job.part,
        "eval_seeds": list(job.eval_seeds),
        "horizon": job.horizon,
        "overrides": {k: str(v) for k, v in sorted(job.overrides.items())},
        # the preset's env options with the job's own fields (so the preset hash below leaves env_options out:
        # presets without any keep the fingerprints they had before the field existed)
        "env_fields": {k: str(v) for k, v in sorted(job.all_env_fields.items())},
        "common_noise": job.common_noise,
        # the preset's settings but those that choose *which* jobs run (--tasks, --variants, --model-seeds, the
        # episode count): a run restricted to some of them reuses and is reused by the whole run's jobs
        "preset": config_hash({k: v for k, v in vars(job.preset).items() if k not in RUN_SELECTION + IN_ENV_FIELDS}),
        "base": checkpoint_digest(job.base),
        "value": checkpoint_digest(job.value),
    }
    return hashlib.sha256(json.dumps(described, sort_keys=True).encode()).hexdigest()


class JobCache:
    """Finished jobs' results under ``root``, one file per job fingerprint."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.reused: list[dict] = []  # what :meth:`load` found this run: job key and the commit it was made at

    def _path(self, fingerprint: str) -> Path:
        return self.root / f"{fingerprint[:32]}.pt"

    def load(self, job):
        """The job's ``(outcomes, extra)`` from an earlier run, or None."""
        import torch

        from lerobot_bgr_tools.evaluate import EpisodeOutcome

        fingerprint = job_fingerprint(job)
        path = self._path(fingerprint)
        if not path.is_file():
            return None
        entry = torch.load(path, weights_only=True)
        if entry.get("fingerprint") != fingerprint:
            return None
        self.reused.append({"job": "/".join(map(str, (job.env_type, *job.key))), "commit": entry.get("commit")})
        return [EpisodeOutcome(**o) for o in entry["outcomes"]], entry["extra"]

    def store(self, job, result) -> None:
        """Keep a finished job's result (written whole, then renamed: a kill never leaves half an entry)."""
        import torch

        outcomes, extra = result
        fingerprint = job_fingerprint(job)
        self.root.mkdir(parents=True, exist_ok=True)
        path = self._path(fingerprint)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        entry = {
            "fingerprint": fingerprint,
            "commit": git_commit()["commit"],
            "outcomes": [o.to_dict() for o in outcomes],
            "extra": extra,
        }
        torch.save(entry, tmp)
        os.replace(tmp, path)
