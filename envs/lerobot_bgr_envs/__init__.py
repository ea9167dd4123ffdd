"""The plugin's tasks as gymnasium envs (ids under ``lerobot_bgr_envs/``) and LeRobot env types.

Importing this package registers the ids only; robosuite is imported when a Franka env is built.
"""

from gymnasium.envs.registration import register, registry

POINT_ID = "lerobot_bgr_envs/PointGoals-v0"
CADDY_ID = "lerobot_bgr_envs/CaddyGrasp-v0"
OBJECTLIFT_ID = "lerobot_bgr_envs/SimObjectLift-v0"

for _id, _entry, _steps in (
    (POINT_ID, "lerobot_bgr_envs.point:PointGoalsEnv", 150),
    (CADDY_ID, "lerobot_bgr_envs.caddy:CaddyGraspEnv", 600),  # paper horizon
    (OBJECTLIFT_ID, "lerobot_bgr_envs.objectlift:SimObjectLiftEnv", 400),  # paper horizon
):
    if _id not in registry:
        register(id=_id, entry_point=_entry, max_episode_steps=_steps)
