"""Configuration of the BGR value head ``bgr_value``."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.types import FeatureType
from lerobot.optim import AdamWConfig
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

from lerobot_bgr.progress import DEFAULT_NUM_BINS

VALUE_INPUTS = ("auto", "images", "state", "images+state")


@PreTrainedConfig.register_subclass("bgr_value")
@dataclass
class BGRValueConfig(PreTrainedConfig):
    """Value head V_phi of Bellman-Guided Retrials: task progress as a categorical distribution.

    Paper: "To Err is Robotic: Rapid Value-Based Trial-and-Error during Deployment" (appendix "Value Function").
    Each camera has its own ResNet-18 encoder; features (and optionally the low-dimensional state) go through
    an MLP to ``num_bins`` logits. Trained with cross-entropy on soft targets: 1/3 on the progress bin and each
    neighbour.

    Args:
        value_inputs: which observations the head reads. ``"images"`` is the paper's choice (it feeds no
            proprio, so the head must use visual evidence of progress); ``"state"`` reads
            ``observation.state`` and ``observation.environment_state`` (for CPU presets without cameras);
            ``"images+state"`` both; ``"auto"`` means ``"images"`` when the features have cameras, else ``"state"``.
        num_bins: categorical bins over progress [0, 1] (paper: 50, i.e. 2 % each).
        soft_targets: the paper's 1/3-1/3-1/3 target; ``False`` trains on one-hot labels.
        pretrained_backbone_weights: torchvision weights name for the ResNet, ``None`` (default) for random
            init, since weights cannot always be downloaded.
        use_group_norm: replace BatchNorm with GroupNorm in the backbone (small CPU batches; must be False with
            pretrained weights).
        image_feature_dim: size each camera's pooled ResNet features are projected to.
        hidden_dims: MLP widths after the concatenated features.
        learn_from_failures: beyond the paper, whose head learns from expert demos only (so nothing it has seen
            looks like a failed grasp). ``True`` also learns from the dataset's failed episodes, e.g. the base
            policy's own rollouts (``lerobot-bgr record-rollouts --merge-with <demos>``): a frame of a failed
            episode followed by at least ``failure_horizon`` steps without success is labelled progress 0 (progress
            is ``1 - steps-to-go / T`` on the monitor's scale, ``T`` the mean successful episode, and from there
            success was more than ``T`` steps away); the frames nearer its end are left out of the loss (all
            their label says is that success was more than their remaining steps away). Successful episodes keep
            the paper's ``t / (T - 1)``. Needs ``success_key``.
        success_key: the per-frame column that says which episodes succeeded (LeRobot's ``next.reward``: an
            episode succeeded iff some frame's value is > 0). Read only with ``learn_from_failures``.
        failure_horizon: steps (see ``learn_from_failures``); ``None`` means ``T``, the mean length of the
            dataset's successful episodes (the ``episode_length_mean`` the monitor's rate comes from).
        episode_length_*: demo statistics recorded from the training dataset (its successful episodes), so the
            monitor's ``expected_progress_per_step`` defaults to ``1 / episode_length_mean``. Filled in by training.
    """

    n_obs_steps: int = 1
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MIN_MAX,
            "ENV": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    value_inputs: str = "auto"
    num_bins: int = DEFAULT_NUM_BINS
    soft_targets: bool = True

    vision_backbone: str = "resnet18"
    pretrained_backbone_weights: str | None = None
    use_group_norm: bool = True
    resize_shape: tuple[int, int] | None = None
    image_feature_dim: int = 128
    hidden_dims: tuple[int, ...] = (256, 256)
    dropout: float = 0.1

    learn_from_failures: bool = False
    success_key: str = "next.reward"
    failure_horizon: int | None = None

    optimizer_lr: float = 3e-4
    optimizer_weight_decay: float = 1e-6
    optimizer_grad_clip_norm: float = 10.0

    episode_length_mean: float | None = None
    episode_length_median: float | None = None
    episode_length_by_task: dict[str, float] = field(default_factory=dict)
    # facts of the demos that bgr derives defaults from. Filled in by training.
    start_state_mean: list[float] | None = None  # mean first observation.state: the recovery's home
    start_action_mean: list[float] | None = None  # mean first action: e.g. what an open gripper is commanded
    action_names: list[str] | None = None  # the dataset's names of the action dims: e.g. which is the gripper

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.value_inputs not in VALUE_INPUTS:
            raise ValueError(f"value_inputs must be one of {VALUE_INPUTS}, got {self.value_inputs!r}")
        if self.num_bins < 2:
            raise ValueError(f"num_bins must be >= 2, got {self.num_bins}")
        if self.n_obs_steps != 1:
            raise ValueError(f"bgr_value scores single observations; n_obs_steps must be 1, got {self.n_obs_steps}")
        if self.failure_horizon is not None and self.failure_horizon < 1:
            raise ValueError(f"failure_horizon must be >= 1 step (or None), got {self.failure_horizon}")
        if self.use_group_norm and self.pretrained_backbone_weights:
            raise ValueError("use_group_norm=True would discard the pretrained backbone's BatchNorm statistics")

    @property
    def resolved_value_inputs(self) -> str:
        if self.value_inputs != "auto":
            return self.value_inputs
        return "images" if self.image_features else "state"

    @property
    def value_image_keys(self) -> list[str]:
        """Camera keys the head reads (sorted, so the encoder order is stable)."""
        return sorted(self.image_features) if "images" in self.resolved_value_inputs else []

    @property
    def value_state_keys(self) -> list[str]:
        """Low-dimensional keys the head reads, in a fixed order."""
        if "state" not in self.resolved_value_inputs:
            return []
        feats = self.input_features or {}
        return [
            k
            for k in (OBS_STATE, OBS_ENV_STATE)
            if k in feats and feats[k].type in (FeatureType.STATE, FeatureType.ENV)
        ]

    @property
    def expected_progress_per_step(self) -> float | None:
        """1 / mean demo length: the progress an expert makes per step, the monitor's default rate."""
        return None if not self.episode_length_mean else 1.0 / self.episode_length_mean

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        available = sorted(self.input_features or {})
        mode = self.resolved_value_inputs
        if "images" in mode and not self.image_features:
            raise ValueError(
                f"bgr_value with value_inputs={self.value_inputs!r} needs camera features "
                f"(observation.images.*), but the inputs are {available}. Use --policy.value_inputs=state for "
                f"a state-only head."
            )
        if "state" in mode and not self.value_state_keys:
            raise ValueError(
                f"bgr_value with value_inputs={self.value_inputs!r} needs {OBS_STATE} or {OBS_ENV_STATE}, "
                f"but the inputs are {available}"
            )
        for key in self.value_image_keys:
            if len(self.image_features[key].shape) != 3:
                raise ValueError(f"camera feature {key} must be (C, H, W), got {self.image_features[key].shape}")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
