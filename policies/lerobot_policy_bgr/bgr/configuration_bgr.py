"""Configuration of the ``bgr`` policy: a diffusion base policy wrapped with Bellman-Guided Retrials."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from lerobot.utils.constants import OBS_STATE

from lerobot_bgr.algorithm import MODES
from lerobot_bgr.progress import DEFAULT_NUM_BINS
from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig


def _default_base() -> DiffusionConfig:
    # No pretrained ResNet weights (they cannot always be downloaded); GroupNorm then, as LeRobot requires.
    return DiffusionConfig(pretrained_backbone_weights=None, use_group_norm=True, device="cpu")


def _load_sub_config(path: str, expected: str, role: str) -> PreTrainedConfig:
    p = Path(path)
    if p.exists() and not (p / "config.json").is_file():
        raise FileNotFoundError(f"{role} checkpoint {p} has no config.json")
    cfg = PreTrainedConfig.from_pretrained(path)
    if cfg.type != expected:
        raise ValueError(f"{role} checkpoint {path} is a {cfg.type!r} policy; bgr needs a {expected!r} one")
    return cfg


@PreTrainedConfig.register_subclass("bgr")
@dataclass
class BGRConfig(PreTrainedConfig):
    """Bellman-Guided Retrials around a LeRobot diffusion policy (the paper's Algorithm 1).

    Paper: "To Err is Robotic: Rapid Value-Based Trial-and-Error during Deployment". At every step the value
    head scores the observation and a progress monitor decides whether the current strategy is failing; on
    a trigger the arm retracts, the failure point is remembered, and later chunks are chosen best-of-N away
    from remembered failures.

    Sub-policies: ``base_policy_path`` / ``value_policy_path`` load trained checkpoints (local folder or hub
    id); without them ``base`` / ``value`` configure fresh sub-policies that ``lerobot-train
    --policy.type=bgr`` trains together. A saved bgr checkpoint holds both in subfolders.

    Modes (one code path for the paper's comparison): ``base`` (no monitoring), ``interval`` (recover every
    ``interval_steps``), ``bgr_no_skew``, ``bgr``.

    Geometry (defaults fit absolute end-effector actions ``[x, y, z, rotvec(3), gripper]`` and a state that
    starts with the end-effector position): skewing compares ``skew_action_dims`` of candidate chunks with
    avoidance points read from ``avoid_state_dims`` of ``avoid_state_key``; recovery starts at the observed
    end-effector position (``eef_pos_state_dims``) and the last commanded orientation and gripper.
    """

    base_policy_path: str | None = None
    value_policy_path: str | None = None
    base: DiffusionConfig = field(default_factory=_default_base)
    value: BGRValueConfig = field(default_factory=lambda: BGRValueConfig(device="cpu"))
    freeze_base: bool | None = None  # None: frozen iff loaded from base_policy_path
    # Inference-time overrides of a loaded base (DDIM with few steps is ~10x cheaper than DDPM-100 on CPU)
    base_noise_scheduler_type: str | None = None
    base_num_inference_steps: int | None = None

    mode: str = "bgr"
    num_samples: int = 10
    k: int = 20
    n_std: float = 2.0
    progress_ratio: float = 1.0
    expected_progress_per_step: float | None = None  # None: 1 / mean demo length, recorded by the value head
    num_bins: int = DEFAULT_NUM_BINS
    interval_steps: int | None = None  # None: mean demo length + interval_buffer (the paper's tuning)
    interval_buffer: int = 20
    max_recoveries: int | None = 20
    # run the value head every step in every mode and keep its distributions (policy.value_trace()): the
    # benchmark calibrates progress_ratio on base-mode rollouts with it (lerobot_bgr.calibration)
    record_values: bool = False

    skew_action_dims: tuple[int, ...] = (0, 1, 2)
    avoid_state_key: str = OBS_STATE
    avoid_state_dims: tuple[int, ...] = (0, 1, 2)
    eef_pos_state_dims: tuple[int, ...] = (0, 1, 2)

    action_position_dims: tuple[int, int] = (0, 3)
    action_rotation_dims: tuple[int, int] | None = (3, 6)
    gripper_index: int | None = 6
    gripper_open: float = -1.0
    lift_axis: int | None = 2
    lift_height: float = 0.10
    home_position: tuple[float, ...] | None = None
    home_rotation: tuple[float, float, float] | None = None
    recovery_open_steps: int = 5
    recovery_lift_steps: int = 15
    recovery_home_steps: int = 20
    recovery_settle_steps: int = 5

    rerun: str | None = None  # None (off), "spawn", "save:<file.rrd>" or "connect:<host:port>"
    rerun_env: int = 0  # which env of a vectorised eval to stream

    optimizer_lr: float = 1e-4
    value_optimizer_lr: float = 3e-4
    optimizer_weight_decay: float = 1e-6

    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=dict)  # sub-policies normalise

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {self.num_samples}")
        if self.k < 1:
            raise ValueError(f"k must be >= 1, got {self.k}")
        if len(self.skew_action_dims) != len(self.avoid_state_dims):
            raise ValueError(
                f"skew_action_dims {self.skew_action_dims} and avoid_state_dims {self.avoid_state_dims} must "
                f"have the same length: Eq. (skew) compares actions with remembered states dim by dim"
            )
        # Sub-configs from checkpoints now, so the dataset windows (delta indices) match a loaded base.
        if self.base_policy_path:
            self.base = _load_sub_config(self.base_policy_path, "diffusion", "base")
        if self.value_policy_path:
            self.value = _load_sub_config(self.value_policy_path, "bgr_value", "value")
        if self.base_noise_scheduler_type is not None:
            self.base.noise_scheduler_type = self.base_noise_scheduler_type
        if self.base_num_inference_steps is not None:
            self.base.num_inference_steps = self.base_num_inference_steps
        if self.value.num_bins != self.num_bins:
            raise ValueError(f"the value head has {self.value.num_bins} bins, the bgr config expects {self.num_bins}")
        for sub in (self.base, self.value):
            sub.device = self.device
        if self.base.pretrained_backbone_weights and not self.base_policy_path:
            logging.getLogger(__name__).warning(
                "bgr base config asks for pretrained backbone weights %s; they must be downloadable",
                self.base.pretrained_backbone_weights,
            )

    @property
    def trains_base(self) -> bool:
        return not self.freeze_base if self.freeze_base is not None else self.base_policy_path is None

    @property
    def observation_delta_indices(self) -> list | None:
        return self.base.observation_delta_indices

    @property
    def action_delta_indices(self) -> list | None:
        return self.base.action_delta_indices

    @property
    def reward_delta_indices(self) -> None:
        return None

    @property
    def drop_n_last_frames(self) -> int:
        return getattr(self.base, "drop_n_last_frames", 0)

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        """Checked against the env/dataset features when the policy is built (see ``BGRPolicy``)."""
