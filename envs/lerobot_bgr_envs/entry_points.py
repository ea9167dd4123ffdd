"""``"module:Name"`` references: the task tables name envs, experts and geometries this way, so that importing a
table never imports robosuite or a peer's package; the object is loaded when a tool needs it."""

from __future__ import annotations

import importlib


def load_object(spec: str):
    """``"lerobot_bgr_envs.caddy:make_env"`` -> that object."""
    module, sep, name = spec.partition(":")
    if not sep or not module or not name:
        raise ValueError(f"expected 'module:Name', got {spec!r}")
    return getattr(importlib.import_module(module), name)
