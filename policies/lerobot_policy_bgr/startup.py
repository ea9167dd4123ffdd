"""What the plugin does when LeRobot imports it at start-up, in one function: :func:`on_lerobot_start`.

LeRobot's CLIs import the plugin (the distribution ``lerobot_policy_bgr``) before they parse their flags. Two
things can only be done then, both about messages, both for the command line that started the process:

- LeRobot's eval config warns "evaluated policy will be built from scratch (random weights)" whenever no
  ``--policy.path`` is given. A ``--policy.type=bgr`` run given its trained sub-policies by path is not random:
  that one line is dropped for it (and only it); the policy logs where its sub-policies come from instead.
- LeRobot parses ``--policy.path``'s ``config.json`` before it builds any plugin policy, and invalid JSON ends in a
  bare ``JSONDecodeError`` that names no file. The file is named first (any policy type: the plugin cannot tell
  a bgr checkpoint from JSON it cannot read).

Nothing else runs at import: no file is read but the one ``--policy.path`` names, and nothing is changed but the
one logging filter.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

_EVAL_LOGGER = "lerobot.configs.eval"


class ScratchWarningFilter(logging.Filter):
    """Drops LeRobot's "built from scratch" line for a bgr policy given its sub-policies by path."""

    def __init__(self, argv: list[str]) -> None:
        super().__init__()
        self.bgr_with_paths = "--policy.type=bgr" in argv and any(
            a.startswith("--policy.base_policy_path=") for a in argv
        )

    def filter(self, record: logging.LogRecord) -> bool:
        return not (self.bgr_with_paths and "built from scratch" in record.getMessage())


def unreadable_policy_config(argv: list[str]) -> str | None:
    """The message naming ``--policy.path``'s ``config.json`` if it is not valid JSON (logged as an error), else
    None (no ``--policy.path``, no such file, or valid JSON)."""
    path = next((a.split("=", 1)[1] for a in argv if a.startswith("--policy.path=")), None)
    config = Path(path) / "config.json" if path else None
    if config is None or not config.is_file():
        return None
    try:
        json.loads(config.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        message = f"{config} is not valid JSON ({err}): LeRobot cannot read --policy.path={path}"
        logging.getLogger("lerobot_policy_bgr").error(message)
        return message
    return None


def on_lerobot_start(argv: list[str]) -> str | None:
    """Install the scratch-warning filter for ``argv`` (replacing one installed before) and name an unreadable
    ``--policy.path`` config; returns that message, or None."""
    logger = logging.getLogger(_EVAL_LOGGER)
    for f in [f for f in logger.filters if isinstance(f, ScratchWarningFilter)]:
        logger.removeFilter(f)
    logger.addFilter(ScratchWarningFilter(argv))
    return unreadable_policy_config(argv)
