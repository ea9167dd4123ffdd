"""LeRobot plugin registration for BGR.

LeRobot imports this module at start-up because the distribution is named ``lerobot_policy_bgr``; importing
it registers the plugin's policy types (``--policy.type=bgr``, ``--policy.type=bgr_value``) and env types
(``--env.type=bgr_point``, ``bgr_caddy``, ``bgr_objectlift``, ``bgr_so101``, ``bgr_fetch``), the simulated robot
(``--robot.type=bgr_sim_franka``) and its scripted teleoperator (``--teleop.type=bgr_scripted_expert``) with
LeRobot's config registries. The method
itself lives in :mod:`lerobot_bgr`; each policy type is a LeRobot configuration/modeling/processor triple in
its own subpackage. The tools around it (``lerobot-bgr``) are in :mod:`lerobot_bgr_tools`.
"""

import sys

from lerobot_bgr_envs.config_scripted_expert import BGRScriptedExpertConfig
from lerobot_bgr_envs.config_sim_franka import BGRSimFrankaConfig
from lerobot_bgr_envs.configs import BGRCaddyEnv, BGRFetchEnv, BGRObjectLiftEnv, BGRPointEnv, BGRSO101Env
from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig
from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig
from lerobot_policy_bgr.startup import on_lerobot_start

on_lerobot_start(sys.argv[1:])  # the plugin's one import-time action (lerobot_policy_bgr.startup says what it does)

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
