"""The plugin's tasks as gymnasium envs (ids under ``lerobot_bgr_envs/``) and LeRobot env types."""

from gymnasium.envs.registration import register, registry

POINT_ID = "lerobot_bgr_envs/PointGoals-v0"

if POINT_ID not in registry:
    register(id=POINT_ID, entry_point="lerobot_bgr_envs.point:PointGoalsEnv", max_episode_steps=150)
