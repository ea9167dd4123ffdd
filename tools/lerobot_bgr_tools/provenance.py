"""Where a results file came from, written into it: the code's commit, the library versions, the preset and a
hash of its settings, and the start-state block with its purpose (a development block one tunes on, or a
held-out block reported once). Without it nobody can check afterwards what was decided before a run."""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import subprocess
from pathlib import Path

LIBRARIES = ("lerobot", "torch", "robosuite", "mujoco", "lerobot_policy_bgr")
BLOCK_PURPOSES = ("development", "held-out")


def git_commit(repo: Path | None = None) -> dict:
    """The checkout's commit and whether its tracked files differ from it; ``None`` outside a git checkout."""
    cwd = repo or Path(__file__).resolve().parents[2]

    def git(*args: str) -> str | None:
        try:
            res = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return res.stdout.strip() if res.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if dirty is None else bool(dirty)}


def config_hash(settings: dict) -> str:
    """A short, order-independent hash of a run's settings (values as their ``str``)."""
    text = json.dumps({k: str(v) for k, v in sorted(settings.items())}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def provenance(preset_name: str, settings: dict, first_seed: int, n_seeds: int, purpose: str, **extra) -> dict:
    """The record every results file keeps (``extra``: anything else the run decided, e.g. ``common_noise``)."""
    if purpose not in BLOCK_PURPOSES:
        raise ValueError(f"the start-state block's purpose must be one of {BLOCK_PURPOSES}, got {purpose!r}")
    versions = {}
    for lib in LIBRARIES:
        try:
            versions[lib] = importlib.metadata.version(lib)
        except importlib.metadata.PackageNotFoundError:
            versions[lib] = None
    return {
        **git_commit(),
        "versions": versions,
        "preset": preset_name,
        "config_hash": config_hash(settings),
        "start_states": {"first": first_seed, "count": n_seeds, "purpose": purpose},
        **extra,
    }
