"""Configuration of the ``bgr`` policy: a diffusion base policy wrapped with Bellman-Guided Retrials."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig

from lerobot_bgr.algorithm import MODES
from lerobot_bgr.monitor import MonitorOptions
from lerobot_bgr.progress import DEFAULT_NUM_BINS
from lerobot_bgr.recovery_options import RecoveryOptions
from lerobot_bgr.skew import SkewOptions
from lerobot_policy_bgr.bgr.base_config import BasePolicyConfig, default_base
from lerobot_policy_bgr.bgr.geometry import ActionSpaceConfig
from lerobot_policy_bgr.bgr.samplers import SAMPLERS, sampler_class_for
from lerobot_policy_bgr.bgr_value.configuration_bgr_value import BGRValueConfig
from lerobot_policy_bgr.checkpoint_safety import is_local

# 3: the base is any supported type, saved with its "type"; 2 (a diffusion base, no "type") reads as before;
# 1 (flat geometry fields) was never released and is not read
CONFIG_VERSION = 3
READ_VERSIONS = (2, 3)


def _load_sub_config(path: str, expected: tuple[str, ...], role: str) -> PreTrainedConfig:
    p = Path(path)
    if p.exists() and not (p / "config.json").is_file():
        raise FileNotFoundError(f"{role} checkpoint {p} has no config.json")
    if not p.exists() and is_local(path):
        raise FileNotFoundError(f"{role} checkpoint {p} does not exist (--policy.{role}_policy_path)")
    cfg = PreTrainedConfig.from_pretrained(path)
    if cfg.type not in expected:
        raise ValueError(f"{role} checkpoint {path} is a {cfg.type!r} policy; bgr needs one of {list(expected)}")
    return cfg


@PreTrainedConfig.register_subclass("bgr")
@dataclass
class BGRConfig(PreTrainedConfig):
    """Bellman-Guided Retrials around a LeRobot diffusion policy (the paper's Algorithm 1).

    Paper: "To Err is Robotic: Rapid Value-Based Trial-and-Error during Deployment". At every step the value
    head scores the observation and a progress monitor decides whether the current strategy is failing; on
    a trigger the robot is driven home, the failure point is remembered, and later chunks are chosen
    best-of-N away from remembered failures.

    Sub-policies: ``base_policy_path`` / ``value_policy_path`` load trained checkpoints (local folder or hub
    id); without them ``base`` / ``value`` configure fresh sub-policies that ``lerobot-train
    --policy.type=bgr`` trains together. A saved bgr checkpoint holds both in subfolders. The base is any LeRobot
    type with a sampler adapter (``lerobot_policy_bgr.bgr.samplers``: ``diffusion``, ``multi_task_dit``), chosen
    by ``--policy.base.type`` (default ``diffusion``) or by the loaded checkpoint.

    Modes (one code path for the paper's comparison): ``base`` (no monitoring), ``interval`` (recover every
    ``interval_steps``), ``bgr_no_skew``, ``bgr``.

    The robot: ``action_space`` (absolute or delta end-effector, or joint positions; which dims), ``recovery``
    (closed loop by default) and ``skew`` (distance scale) — see ``lerobot_policy_bgr.bgr.geometry``. Their
    defaults fit the common layouts, so usually only ``--policy.action_space.type`` is needed.

    Everything is checked in :meth:`validate` when the policy is built, and sub-checkpoint configs are read
    on first use (:meth:`resolve_sub_configs`), not while the CLI parses: errors then reach the user with
    their own message.
    """

    base_policy_path: str | None = None
    value_policy_path: str | None = None
    # the base policy's config, any type with a sampler adapter (--policy.base.type; default diffusion)
    base: BasePolicyConfig = field(default_factory=default_base)
    value: BGRValueConfig = field(default_factory=lambda: BGRValueConfig(device="cpu"))
    freeze_base: bool | None = None  # None: frozen iff loaded from base_policy_path
    # Inference-time overrides of a loaded base (DDIM with few steps is ~10x cheaper than DDPM-100 on CPU); the
    # steps are the base's sampler steps: denoising steps, or integration steps of a flow-matching base
    base_noise_scheduler_type: str | None = None
    base_num_inference_steps: int | None = None

    mode: str = "bgr"
    num_samples: int = 10
    # encode each env's observations once and share the encoding among its num_samples candidates (the same
    # chunks as repeating the observation; False samples the repeated rows, e.g. to compare)
    encode_once: bool = True
    # denoising steps for the num_samples candidates of an env that has failed before (None: the base's own, the
    # paper); fewer cut what skew costs on a CPU, where the N-row denoising loop is most of it (beyond the paper:
    # docs/decisions.md, "Cost per step"). An env drawing one chunk always uses the base's steps
    candidate_num_inference_steps: int | None = None
    k: int = 20
    n_std: float = 2.0
    progress_ratio: float = 1.0
    # score each env's observation every value_stride-th step only (1: every step, the paper); the test still
    # compares values k steps apart (k must be a multiple), so a shortfall is seen up to value_stride - 1 steps
    # later, for 1 / value_stride of the value head's cost (docs/decisions.md, "Cost per step")
    value_stride: int = 1
    # which envs a value_stride > 1 scores at a step: "staggered" (env i at steps t with (t + i) % s == 0: about
    # num_envs / s per step, the lowest per-step peak) or "aligned" (all envs every s-th step: one batched pass,
    # the lowest mean where batching pays, e.g. a camera value head over many envs or on a GPU)
    value_stride_phase: str = "staggered"
    # beyond the paper (false: the paper's test everywhere): no trigger where the value k steps ago is within the
    # expected k-step progress of the value head's top bin; demos end at success, so a head reads ~1 over the last
    # frames of a good attempt and cannot rise further, which the paper's test calls a shortfall
    skip_near_done: bool = False
    # which steps of an attempt the progress test may trigger at: "always" (the paper) or another rule of the
    # table lerobot_bgr.rules.JUDGE_RULES, e.g. "before_grasp" = only until the attempt commands a grasp
    # (action_space.grasp_threshold), leaving a failed grasp to the base's own re-grasp (docs/decisions.md)
    judge: str = "always"
    expected_progress_per_step: float | None = None  # None: 1 / mean demo length, recorded by the value head
    num_bins: int = DEFAULT_NUM_BINS
    interval_steps: int | None = None  # None: mean demo length + interval_buffer (the paper's tuning)
    interval_buffer: int = 20
    max_recoveries: int | None = 20
    # run the value head every step in every mode and keep its distributions (policy.value_trace()): the
    # benchmark calibrates progress_ratio on base-mode rollouts with it (lerobot_bgr.calibration)
    record_values: bool = False

    action_space: ActionSpaceConfig = field(default_factory=ActionSpaceConfig)
    recovery: RecoveryOptions = field(default_factory=RecoveryOptions)
    skew: SkewOptions = field(default_factory=SkewOptions)

    rerun: str | None = None  # None (off), "spawn", "save:<file.rrd>" or "connect:<host:port>"
    rerun_env: int = 0  # which env of a vectorised eval to stream
    # a JSON-lines file that receives one line per env and control step: its StepRecord (value, bound, trigger,
    # recovery, chosen candidate) and the episode index (counted by reset()); for lerobot-rollout /
    # lerobot-record runs, whose datasets have no column for BGR's decisions. None: not written
    telemetry_path: str | None = None
    # the step records kept in memory (policy.telemetry) per rollout: past this many the oldest are dropped, with
    # a warning, so a deployment that never resets (lerobot-rollout's base / sentry / highlight strategies) stays
    # bounded; telemetry_path keeps every record on disk
    telemetry_max_records: int = 100_000

    optimizer_lr: float = 1e-4
    value_optimizer_lr: float = 3e-4
    optimizer_weight_decay: float = 1e-6

    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=dict)  # sub-policies normalise
    config_version: int = CONFIG_VERSION

    def __post_init__(self) -> None:
        super().__post_init__()
        self._resolved = False

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, **kwargs) -> BGRConfig:
        """LeRobot's config loader, after naming a local ``config.json`` that is not valid JSON (the loader's own
        ``JSONDecodeError`` names no file)."""
        from lerobot_policy_bgr.checkpoint_safety import read_json_config

        config = Path(str(pretrained_name_or_path)) / "config.json"
        if config.is_file():
            read_json_config(config, "bgr config")
        return super().from_pretrained(pretrained_name_or_path, **kwargs)

    def resolve_sub_configs(self) -> None:
        """Read the sub-checkpoints' configs (once), so the dataset windows match a loaded base, and apply
        the inference overrides."""
        if getattr(self, "_resolved", False):
            return
        if self.base_policy_path:
            self.base = _load_sub_config(self.base_policy_path, tuple(SAMPLERS), "base")
        if self.value_policy_path:
            self.value = _load_sub_config(self.value_policy_path, ("bgr_value",), "value")
        adapter = sampler_class_for(self.base.type)
        adapter.check_overrides(self.base, self.base_noise_scheduler_type)
        if self.base_noise_scheduler_type is not None:
            self.base.noise_scheduler_type = self.base_noise_scheduler_type
        if self.base_num_inference_steps is not None:
            setattr(self.base, adapter.steps_field(self.base), self.base_num_inference_steps)
        for sub in (self.base, self.value):
            sub.device = self.device
        self._resolved = True
        weights = getattr(self.base, "pretrained_backbone_weights", None)
        if weights and not self.base_policy_path:
            logging.getLogger(__name__).warning(
                "bgr base config asks for pretrained backbone weights %s; they must be downloadable", weights
            )

    def validate(self) -> None:
        """Every check that needs no model: raised when the policy is built, each with its own message."""
        if self.config_version not in READ_VERSIONS:
            raise ValueError(
                f"bgr config_version {self.config_version} is not supported (this reads {list(READ_VERSIONS)})"
            )
        if self.mode not in MODES:
            raise ValueError(f"--policy.mode must be one of {MODES}, got {self.mode!r}")
        if self.telemetry_max_records < 1:
            raise ValueError(f"--policy.telemetry_max_records must be >= 1, got {self.telemetry_max_records}")
        if self.num_samples < 1:
            raise ValueError(f"--policy.num_samples must be >= 1, got {self.num_samples}")
        self.monitor_options().validate(obstruction_lag=self.action_space.obstruction_lag)
        if self.interval_steps is not None and self.interval_steps < 1:
            raise ValueError(f"--policy.interval_steps must be >= 1, got {self.interval_steps}")
        if self.base_num_inference_steps is not None and self.base_num_inference_steps < 1:
            raise ValueError(f"--policy.base_num_inference_steps must be >= 1, got {self.base_num_inference_steps}")
        steps = self.candidate_num_inference_steps
        if steps is not None and steps < 1:
            raise ValueError(f"--policy.candidate_num_inference_steps must be >= 1, got {steps}")
        for part in (self.action_space, self.recovery):
            part.validate()
        self.skew.validate(obstruction_lag=self.action_space.obstruction_lag)
        if self.recovery.mode == "open_loop" and self.action_space.type != "absolute_ee":
            raise ValueError(
                f"--policy.recovery.mode=open_loop plays a fixed plan of absolute end-effector targets; "
                f"{self.action_space.type} actions need --policy.recovery.mode=closed_loop"
            )
        self.resolve_sub_configs()
        most = sampler_class_for(self.base.type).max_steps_of(self.base)
        if steps is not None and most is not None and steps > most:
            raise ValueError(
                f"--policy.candidate_num_inference_steps={steps} exceeds the base's {most} training timesteps"
            )
        if self.value.num_bins != self.num_bins:
            raise ValueError(f"the value head has {self.value.num_bins} bins, the bgr config expects {self.num_bins}")

    def monitor_options(self) -> MonitorOptions:
        """The progress test's options as these flat flags set them (the core checks them)."""
        return MonitorOptions(
            k=self.k,
            n_std=self.n_std,
            progress_ratio=self.progress_ratio,
            expected_progress_per_step=self.expected_progress_per_step,
            stride=self.value_stride,
            stride_phase=self.value_stride_phase,
            skip_near_done=self.skip_near_done,
            judge=self.judge,
            max_recoveries=self.max_recoveries,
        )

    @property
    def trains_base(self) -> bool:
        return not self.freeze_base if self.freeze_base is not None else self.base_policy_path is None

    @property
    def observation_delta_indices(self) -> list | None:
        self.resolve_sub_configs()
        return self.base.observation_delta_indices

    @property
    def action_delta_indices(self) -> list | None:
        self.resolve_sub_configs()
        return self.base.action_delta_indices

    @property
    def reward_delta_indices(self) -> None:
        return None

    @property
    def drop_n_last_frames(self) -> int:
        self.resolve_sub_configs()
        return getattr(self.base, "drop_n_last_frames", 0)

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        """Checked against the env/dataset features when the policy is built (see ``BGRPolicy``)."""


_PARTS = {"action_space": ActionSpaceConfig, "recovery": RecoveryOptions, "skew": SkewOptions}


def make_bgr_config(*layers: dict, **fields) -> BGRConfig:
    """A ``BGRConfig`` from layers of overrides, later ones winning, merged part by part: a layer may give
    ``{"recovery": {"mode": "open_loop"}}`` (a dict of that part's fields) without dropping another layer's
    ``recovery.home_position``."""
    merged: dict = {}
    for layer in (*layers, fields):
        for key, value in layer.items():
            if key in _PARTS and isinstance(value, dict):
                merged[key] = {**merged.get(key, {}), **value}
            else:
                merged[key] = value
    for key, cls in _PARTS.items():
        if isinstance(merged.get(key), dict):
            merged[key] = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in merged[key].items()})
    return BGRConfig(**merged)
