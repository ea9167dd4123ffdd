"""What the plugin does when LeRobot imports it at start-up, in one function: :func:`on_lerobot_start`.

LeRobot's CLIs import the plugin (the distribution ``lerobot_policy_bgr``) before they parse their flags. Two
things can only be done then, both about messages, both for the command line that started the process:

- LeRobot warns twice that a policy without ``--policy.path`` is new: its eval config that it "will be built from
  scratch (random weights)", its policy factory (on the root logger) "You are instantiating a policy from
  scratch ... infinite values". A ``--policy.type=bgr`` run given its trained sub-policies by path is neither:
  those two lines are dropped for it (and only it); the policy logs where its sub-policies come from instead.
- LeRobot parses ``--policy.path``'s ``config.json`` before it builds any plugin policy, and invalid JSON ends in a
  bare ``JSONDecodeError`` that names no file. The file is named first (any policy type: the plugin cannot tell
  a bgr checkpoint from JSON it cannot read).

- Where torchcodec is installed but cannot load (no FFmpeg shared libraries), LeRobot's video-backend probe logs
  the loader's whole error, about 60 lines, every time a tool opens a dataset without a backend (twice per
  ``lerobot-train``). It falls back to pyav, which works; that record is shortened to its last, one-line sentence.

Nothing else runs at import: no file is read but the one ``--policy.path`` names, and nothing is changed but the
logging filters on those three loggers.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

_EVAL_LOGGER = "lerobot.configs.eval"
_PROBE_LOGGER = "lerobot.utils.import_utils"
_PROBE_LINE = "'torchcodec' is installed but cannot be loaded"
_SCRATCH_LINES = {_EVAL_LOGGER: "built from scratch", "root": "You are instantiating a policy from scratch"}


class ScratchWarningFilter(logging.Filter):
    """Drops LeRobot's "from scratch" lines for a bgr policy given its sub-policies by path."""

    def __init__(self, argv: list[str]) -> None:
        super().__init__()
        self.bgr_with_paths = "--policy.type=bgr" in argv and any(
            a.startswith("--policy.base_policy_path=") for a in argv
        )

    def filter(self, record: logging.LogRecord) -> bool:
        line = _SCRATCH_LINES.get(record.name)
        return not (self.bgr_with_paths and line is not None and line in record.getMessage())


class ShortProbeFilter(logging.Filter):
    """Shortens LeRobot's "torchcodec is installed but cannot be loaded" warning to one line (it keeps it)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if _PROBE_LINE in (message := record.getMessage()):
            record.msg, record.args = message[message.index(_PROBE_LINE) :].replace(" (see the error above)", ""), ()
        return True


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
    """Install the scratch-warning filter for ``argv`` on the two loggers (replacing one installed before) and
    name an unreadable ``--policy.path`` config; returns that message, or None."""
    for name in _SCRATCH_LINES:
        logger = logging.getLogger(None if name == "root" else name)
        for f in [f for f in logger.filters if isinstance(f, ScratchWarningFilter)]:
            logger.removeFilter(f)
        logger.addFilter(ScratchWarningFilter(argv))
    probe = logging.getLogger(_PROBE_LOGGER)
    if not any(isinstance(f, ShortProbeFilter) for f in probe.filters):
        probe.addFilter(ShortProbeFilter())
    return unreadable_policy_config(argv)
