"""The plugin's tasks as gymnasium envs (ids under ``lerobot_bgr_envs/``) and LeRobot env types.

Importing this package registers the ids only; robosuite is imported when a Franka env is built.
"""

import logging

from gymnasium.envs.registration import register, registry

# robosuite nags at import about optional setup that these tasks do not use (a private macro file, the
# robosuite_models robots, mink IK for GR1); drop exactly those lines so real warnings stay visible
_ROBOSUITE_SETUP_NAGS = (
    "No private macro file found",
    "It is recommended to use a private macro file",
    "To setup, run:",
    "Could not import robosuite_models",
    "Could not load the mink-based whole-body IK",
)
logging.getLogger("robosuite_logs").addFilter(lambda record: not str(record.msg).startswith(_ROBOSUITE_SETUP_NAGS))

POINT_ID = "lerobot_bgr_envs/PointGoals-v0"
CADDY_ID = "lerobot_bgr_envs/CaddyGrasp-v0"
OBJECTLIFT_ID = "lerobot_bgr_envs/SimObjectLift-v0"
SO101_ID = "lerobot_bgr_envs/SO101PickPlace-v0"
FETCH_ID = "lerobot_bgr_envs/FetchPickPlace-v0"

for _id, _entry, _steps in (
    (POINT_ID, "lerobot_bgr_envs.point:PointGoalsEnv", 150),
    (CADDY_ID, "lerobot_bgr_envs.caddy:CaddyGraspEnv", 600),  # paper horizon
    (OBJECTLIFT_ID, "lerobot_bgr_envs.objectlift:SimObjectLiftEnv", 400),  # paper horizon
    # the scripted expert takes 45-65 steps at 10 Hz; room for three retries
    (SO101_ID, "lerobot_bgr_envs.so101:SO101PickPlaceEnv", 200),
    # the scripted expert takes 20-40 steps at 25 Hz; the peer's own limit (50) leaves no room for retries
    (FETCH_ID, "lerobot_bgr_envs.fetch:FetchPickPlaceEnv", 200),
):
    if _id not in registry:
        register(id=_id, entry_point=_entry, max_episode_steps=_steps)
