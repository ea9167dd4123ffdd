"""LeRobot plugin registration for BGR.

LeRobot imports this module at start-up because the distribution is named ``lerobot_policy_bgr``; importing
it registers the plugin's policy types and env types with LeRobot's config registries. The method itself
lives in :mod:`lerobot_bgr`.
"""
