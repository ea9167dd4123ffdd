"""LeRobot plugin registration for BGR.

LeRobot imports this module at start-up because the distribution is named ``lerobot_policy_bgr``; importing
it registers the plugin's policy types (``--policy.type=bgr``, ``--policy.type=bgr_value``) and env types
(``--env.type=bgr_point``, ``bgr_caddy``, ``bgr_objectlift``, ``bgr_so101``, ``bgr_fetch``), the simulated robot
(``--robot.type=bgr_sim_franka``) and its scripted teleoperator (``--teleop.type=bgr_scripted_expert``) with
LeRobot's config registries. The method
itself lives in :mod:`lerobot_bgr`; each policy type is a LeRobot configuration/modeling/processor triple in
its own subpackage.
"""

import logging
import sys

from lerobot_bgr_envs.config_scripted_expert import BGRScriptedExpertConfig
from lerobot_bgr_envs.config_sim_franka import BGRSimFrankaConfig
from lerobot_bgr_envs.configs import BGRCaddyEnv, BGRFetchEnv, BGRObjectLiftEnv, BGRPointEnv, BGRSO101Env
from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig
from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig


def _not_a_scratch_bgr(record: logging.LogRecord) -> bool:
    """LeRobot's eval config warns "evaluated policy will be built from scratch (random weights)" whenever no
    --policy.path is given. A bgr policy given its trained sub-policies by path is not random: drop that line
    for it (and only it); the policy logs where its sub-policies come from instead."""
    argv = sys.argv[1:]
    bgr_with_paths = "--policy.type=bgr" in argv and any(a.startswith("--policy.base_policy_path=") for a in argv)
    return not (bgr_with_paths and "built from scratch" in record.getMessage())


logging.getLogger("lerobot.configs.eval").addFilter(_not_a_scratch_bgr)


def _name_an_unparsable_policy_config(argv: list[str]) -> str | None:
    """LeRobot parses ``--policy.path``'s config.json before it builds any plugin policy, and invalid JSON ends
    in a bare ``JSONDecodeError`` that names no file. The plugin is imported just before that parse, so it names
    the file first (any policy type: it cannot tell a bgr checkpoint from JSON it cannot read)."""
    import json
    from pathlib import Path

    path = next((a.split("=", 1)[1] for a in argv if a.startswith("--policy.path=")), None)
    config = Path(path) / "config.json" if path else None
    if config is None or not config.is_file():
        return None
    try:
        json.loads(config.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        message = f"{config} is not valid JSON ({err}): LeRobot cannot read --policy.path={path}"
        logging.getLogger(__name__).error(message)
        return message
    return None


_name_an_unparsable_policy_config(sys.argv[1:])

__all__ = [
    "BGRCaddyEnv",
    "BGRConfig",
    "BGRFetchEnv",
    "BGRObjectLiftEnv",
    "BGRPointEnv",
    "BGRSO101Env",
    "BGRScriptedExpertConfig",
    "BGRSimFrankaConfig",
    "BGRValueConfig",
]
