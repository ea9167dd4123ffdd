"""A tiny random CLIP served from a private hub cache, offline, for ``multi_task_dit`` bases in tests.

In-process the cache and offline mode are patched into ``huggingface_hub.constants`` (read at call time by
``hf_hub_download`` and transformers); :func:`clip_env` gives the same to a subprocess (``lerobot-train``,
``lerobot-eval``) through the environment.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import pytest

CLIP_REPO = "bgr-test/tiny-clip"  # contains "clip", as multi_task_dit requires of its encoder names


def make_clip_cache(tmp: Path) -> Path:
    """A hub cache under ``tmp`` holding :data:`CLIP_REPO`; skips the test where transformers is missing (the
    ``multi-task-dit`` extra, which CI installs)."""
    pytest.importorskip("transformers", reason="multi_task_dit needs the multi-task-dit extra (transformers)")
    from lerobot_bgr_tools.offline_clip import install_in_hub_cache, save_clip

    cache = tmp / "hub"
    if not (cache / ("models--" + CLIP_REPO.replace("/", "--"))).exists():
        install_in_hub_cache(save_clip(tmp / "clip"), CLIP_REPO, cache)
    return cache


@contextlib.contextmanager
def offline_clip(tmp: Path):
    """Within: ``from_pretrained(CLIP_REPO)`` loads the tiny CLIP from a cache under ``tmp``, offline."""
    import huggingface_hub.constants as constants

    cache = make_clip_cache(tmp)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(constants, "HF_HUB_CACHE", str(cache))
        mp.setattr(constants, "HF_HUB_OFFLINE", True)
        yield CLIP_REPO


def clip_env(tmp: Path) -> dict[str, str]:
    """Environment variables under which a subprocess loads :data:`CLIP_REPO` from the cache under ``tmp``."""
    return {"HF_HUB_CACHE": str(make_clip_cache(tmp)), "HF_HUB_OFFLINE": "1"}
