"""LeRobot plugin registration for BGR.

LeRobot imports this module at start-up because the distribution is named ``lerobot_policy_bgr``; importing
it registers the plugin's policy types (``--policy.type=bgr``, ``--policy.type=bgr_value``) and env types
(``--env.type=bgr_point``, ``bgr_caddy``, ``bgr_objectlift``) with LeRobot's config registries. The method
itself lives in :mod:`lerobot_bgr`; each policy type is a LeRobot configuration/modeling/processor triple in
its own subpackage.
"""

from lerobot_bgr_envs.configs import BGRCaddyEnv, BGRObjectLiftEnv, BGRPointEnv
from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig
from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig

__all__ = ["BGRCaddyEnv", "BGRConfig", "BGRObjectLiftEnv", "BGRPointEnv", "BGRValueConfig"]
