"""``--env-option KEY=VALUE``: a task's own env keywords (e.g. SO-101's ``reset_posture``) for the tools that
build its env outside LeRobot's ``--env.*`` flags (``collect``, ``record-rollouts``), parsed and checked before any
work starts."""

from __future__ import annotations

import inspect

from lerobot_bgr_envs.entry_points import load_object
from lerobot_bgr_envs.tasks import TASKS


def parse_env_options(items: list[str]) -> dict[str, str]:
    """``--env-option KEY=VALUE`` flags as a dict; a malformed or repeated key is refused, naming it."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SystemExit(f"--env-option {item!r}: expected KEY=VALUE (e.g. reset_posture=settled)")
        if key.strip() in out:
            raise SystemExit(f"--env-option {key.strip()!r} is given twice")
        out[key.strip()] = value.strip()
    return out


FLAGGED = ("task", "obs_type", "image_size", "control")  # env keywords collect has flags of its own for


def check_env_options(env: str, options: dict) -> None:
    """Refuse, before any worker starts, keywords the task's env constructor does not take, and values it
    rejects (one env is built with them)."""
    if not options:
        return
    flagged = sorted(set(options) & set(FLAGGED))
    if flagged:
        raise SystemExit(f"--env-option {', '.join(flagged)}: use the --{flagged[0].replace('_', '-')} flag")
    make_env = load_object(TASKS[env].make_env)
    try:
        inspect.signature(make_env).bind("train", **options)
    except TypeError:
        params = [p for p in inspect.signature(make_env).parameters if p not in FLAGGED]
        raise SystemExit(
            f"--env-option: {env}'s env takes {', '.join(params) or 'no options'}; got {', '.join(options)}"
        ) from None
    try:
        make_env("train", **options).close()
    except ValueError as err:
        raise SystemExit(f"--env-option for {env}: {err}") from None
