"""``--robot.type=bgr_sim_franka``: our robosuite Franka tasks as a LeRobot ``Robot``, for LeRobot's robot CLIs.

Registered when the plugin is imported (LeRobot's CLIs import ``lerobot_policy_*`` distributions); nothing here
imports robosuite. The robot itself is :class:`lerobot_bgr_envs.sim_franka.BGRSimFranka`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot.robots.config import RobotConfig

SIM_TASKS = ("bgr_caddy", "bgr_objectlift")


@RobotConfig.register_subclass("bgr_sim_franka")
@dataclass(kw_only=True)
class BGRSimFrankaConfig(RobotConfig):
    # which of our Franka scenes: bgr_caddy (CaddyGrasp) or bgr_objectlift (SimObjectLift)
    task: str = "bgr_caddy"
    # the task's variant, as the env's --env.task (train / test for CaddyGrasp; train / test / adversarial ...)
    variant: str = "train"
    # ee: absolute end-effector targets [x, y, z, rx, ry, rz, gripper] (the env's convention); joint: 7 joint
    # positions + gripper
    control: str = "ee"
    # side of the square agentview / eye_in_hand camera images; 0 = no cameras (proprio only)
    image_size: int = 96
    # scene i (the i-th reset since connect) starts from seed + i, so a session is reproducible
    seed: int = 0
    # steps the task must hold its success before it counts (as the env's hold_steps)
    hold_steps: int = 3
    # the recorder's phases, for a scene reset that fits lerobot-record / lerobot-rollout (set them equal to
    # --dataset.episode_time_s / --dataset.reset_time_s): the scene resets on the first call after an episode's
    # time is up, and the arm stays parked there until the reset phase is over (see sim_franka.py); None = the
    # scene resets only on LeRobot's return-to-initial-position command
    episode_time_s: float | None = None
    reset_time_s: float = 0.0
    # optional JSON-lines log, one line per control step: scene, step in scene, success so far, scene reset;
    # LeRobot's datasets have no column for success (rollout keeps only .pos/.vel scalars), so it lives here
    events_path: Path | None = None

    def validate(self) -> None:
        """Every check, each naming its flag. Called when the robot is built, not in ``__post_init__``: draccus
        reports any ``__post_init__`` error only as "Couldn't instantiate class BGRSimFrankaConfig"."""
        if self.task not in SIM_TASKS:
            raise ValueError(f"--robot.task={self.task!r}: expected one of {SIM_TASKS}")
        if self.control not in ("ee", "joint"):
            raise ValueError(f"--robot.control={self.control!r}: expected 'ee' or 'joint'")
        if self.image_size != 0 and not 32 <= self.image_size <= 256:
            raise ValueError(f"--robot.image_size={self.image_size}: use 0 (no cameras) or 32..256")
        if self.episode_time_s is not None and self.episode_time_s <= 0:
            raise ValueError(f"--robot.episode_time_s={self.episode_time_s}: must be > 0 (or null)")
        if self.reset_time_s < 0:
            raise ValueError(f"--robot.reset_time_s={self.reset_time_s}: must be >= 0")
        if self.hold_steps < 1:
            raise ValueError(f"--robot.hold_steps={self.hold_steps}: must be >= 1")
