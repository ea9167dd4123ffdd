"""The plugin's tasks as gymnasium envs (ids under ``lerobot_bgr_envs/``) and LeRobot env types.

Importing this package registers the ids of the task registry (``tasks.py``) only; robosuite is imported when a
Franka env is built.
"""

import logging
import os

# headless rendering for every task, the peers' too: robosuite picks EGL on Linux by itself, but the SO-101 and
# Fetch envs render through MuJoCo's default (GLFW), which needs a display — lerobot-eval's videos then fail with
# "gladLoadGL error". MuJoCo reads MUJOCO_GL once, when it is first imported, so this must run before that; a value
# the user set is kept.
os.environ.setdefault("MUJOCO_GL", "egl")

from gymnasium.envs.registration import register, registry  # noqa: E402

from lerobot_bgr_envs.tasks import TASKS  # noqa: E402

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

POINT_ID = TASKS["bgr_point"].gym_id
CADDY_ID = TASKS["bgr_caddy"].gym_id
OBJECTLIFT_ID = TASKS["bgr_objectlift"].gym_id
SO101_ID = TASKS["bgr_so101"].gym_id
FETCH_ID = TASKS["bgr_fetch"].gym_id

for _task in TASKS.values():
    if _task.gym_id not in registry:
        register(id=_task.gym_id, entry_point=_task.env_class, max_episode_steps=_task.horizon)
