"""The scripted Franka expert (``experts.py``) behind LeRobot's ``Teleoperator`` API.

A teleoperator gets no observations, so this one is *privileged*: it reads the scene of the ``bgr_sim_franka``
connected in the same process (``--teleop.robot_id`` = ``--robot.id``), as the expert reads the env when
``lerobot-bgr collect`` records. A fresh expert plans each new scene; while the robot is parked (its reset phase)
it asks the arm to hold. Expert-only behaviour: no retries; a failed grasp stays failed (the robot's events log
says which scenes were solved, so failed demos can be dropped).
"""

from __future__ import annotations

import numpy as np
from lerobot.teleoperators.teleoperator import Teleoperator

from lerobot_bgr_envs.config_scripted_expert import BGRScriptedExpertConfig
from lerobot_bgr_envs.entry_points import load_object
from lerobot_bgr_envs.sim_franka import EE_ACTIONS, connected_sim_franka
from lerobot_bgr_envs.tasks import TASKS


class BGRScriptedExpert(Teleoperator):
    config_class = BGRScriptedExpertConfig
    name = "bgr_scripted_expert"

    def __init__(self, config: BGRScriptedExpertConfig):
        super().__init__(config)
        self.config = config
        self._connected = False
        self._expert = None
        self._scene = None

    @property
    def action_features(self) -> dict:
        return {f"{n}.pos": float for n in EE_ACTIONS}

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def connect(self, calibrate: bool = True) -> None:
        # lerobot-record connects the teleoperator before the robot: the robot is looked up on first use
        self._connected = True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_action(self) -> dict:
        robot = connected_sim_franka(self.config.robot_id)
        if robot.config.control != "ee":
            raise ValueError(
                f"bgr_scripted_expert drives end-effector targets; --robot.control={robot.config.control!r} "
                "takes joint positions (record joint demos with `lerobot-bgr collect --control joint`)"
            )
        if robot.scene != self._scene:
            self._expert = self._make_expert(robot)
            self._scene = robot.scene
        if robot.parked:
            action = robot.env.eef_state().copy()  # hold where it stands (a fresh scene: gripper open)
            action[6] = -1.0
        else:
            action = self._expert.act()
        return {f"{n}.pos": float(v) for n, v in zip(EE_ACTIONS, action, strict=True)}

    def _make_expert(self, robot):
        rng = np.random.default_rng(self.config.seed + robot.scene)
        return load_object(TASKS[robot.config.task].expert)(robot.env, rng)

    def send_feedback(self, feedback: dict) -> None:
        pass

    def disconnect(self) -> None:
        self._connected = False
