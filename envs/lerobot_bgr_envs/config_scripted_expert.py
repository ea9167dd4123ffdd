"""``--teleop.type=bgr_scripted_expert``: our privileged scripted expert as a LeRobot ``Teleoperator``.

It makes ``lerobot-record --robot.type=bgr_sim_franka`` record expert demos with LeRobot's own recorder (and so
testable without a person at a keyboard). Registered when the plugin is imported; the teleoperator itself is
:class:`lerobot_bgr_envs.scripted_expert.BGRScriptedExpert`.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("bgr_scripted_expert")
@dataclass(kw_only=True)
class BGRScriptedExpertConfig(TeleoperatorConfig):
    # the --robot.id of the bgr_sim_franka whose scene the expert reads (privileged: object pose, affordances)
    robot_id: str | None = None
    # the expert's own choices (grasp point, affordance) for scene i come from seed + i
    seed: int = 0
