"""LeRobot ``EnvConfig`` types of the plugin's tasks (``--env.type=...``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from lerobot_bgr_envs import POINT_ID
from lerobot_bgr_envs.point import TASKS as POINT_TASKS


@EnvConfig.register_subclass("bgr_point")
@dataclass
class BGRPointEnv(EnvConfig):
    """PointGoals (``lerobot_bgr_envs.point``): ``--env.type=bgr_point --env.task=test``."""

    task: str | None = "train"
    fps: int = 20
    episode_length: int = 150
    obs_type: str = "state"
    num_blocked: int = 2
    image_size: int = 32
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
            "pixels/top": f"{OBS_IMAGES}.top",
        }
    )

    def __post_init__(self) -> None:
        if self.task not in POINT_TASKS:
            raise ValueError(f"unknown bgr_point task {self.task!r}; expected one of {POINT_TASKS}")
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(2,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(2,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(8,)),
        }
        if self.obs_type == "pixels_state":
            self.features["pixels/top"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3)
            )
        elif self.obs_type != "state":
            raise ValueError(f"obs_type must be 'state' or 'pixels_state', got {self.obs_type!r}")

    @property
    def package_name(self) -> str:
        return "lerobot_bgr_envs"

    @property
    def gym_id(self) -> str:
        return POINT_ID

    @property
    def gym_kwargs(self) -> dict:
        return {
            "task": self.task,
            "obs_type": self.obs_type,
            "num_blocked": self.num_blocked,
            "image_size": self.image_size,
            "max_episode_steps": self.episode_length,
        }
