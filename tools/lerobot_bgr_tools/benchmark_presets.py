"""The benchmark's tasks and named presets: what each preset collects, trains and evaluates.

Presets differ in scale (demos, training steps, model seeds, episodes) and in what the policies see; each
Franka preset is one base setup with a few fields replaced, so the difference between presets reads off here.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from lerobot_bgr.rules import DEFAULT_FALSE_TRIGGER_RATE
from lerobot_bgr_envs.tasks import TASKS  # the task registry: env config, geometry, horizon per env type

METHODS = ("base", "interval", "bgr_no_skew", "bgr")


@dataclass(frozen=True)
class Preset:
    tasks: dict[str, tuple[str, ...]]  # env type -> evaluated variants
    demos: int
    base_steps: int
    value_steps: int
    model_seeds: tuple[int, ...]
    episodes: int  # per method, variant and model seed
    horizon: int | None = None  # None: each task's own (the paper's)
    batch_size: int = 8
    obs_type: str = "state"  # what the demos record and the policies see
    image_size: int = 84
    base_args: tuple[str, ...] = field(default_factory=tuple)
    value_args: tuple[str, ...] = field(default_factory=tuple)
    bgr_args: dict = field(default_factory=dict)  # BGRConfig overrides (e.g. k, num_samples)
    train_batch_size: int = 64
    demos_by_task: dict[str, int] = field(default_factory=dict)  # overrides ``demos`` per env type
    base_steps_by_task: dict[str, int] = field(default_factory=dict)  # overrides ``base_steps`` per env type
    # base rollouts on ``train`` that calibrate the monitor's progress_ratio to the base's pace (0: the paper's
    # ratio 1; see lerobot_bgr.calibration)
    calibration_episodes: int = 32
    # the split-conformal rule's target false-trigger rate on those rollouts (lerobot_bgr.calibration:
    # conformal_progress_ratio); where it cannot be certified (too few successes, or too many that lose progress
    # with confidence) the quantile-0 rule sets the ratio and the record says why. None: the quantile-0 rule only.
    # alpha, DEFAULT_FALSE_TRIGGER_RATE (0.1) as calibrate's. Results made before it was the default used 0.2 (their
    # provenance records the preset's fields); the strong presets keep 0.2, as their evaluation plan was registered
    # with it (benchmarks/results/strong/plan.md). 0.2 on the kept `quick` SimObjectLift models cut 11 of 64 good
    # first attempts where ratio 1 cut 30 (docs/results.md, "A calibrated monitor")
    calibration_target_rate: float | None = DEFAULT_FALSE_TRIGGER_RATE
    # lerobot-train --save_freq (None: only at the end); a killed benchmark resumes training from the last one
    save_freq: int | None = None
    # base rollouts on held-out train and test start states that measure the base-quality gate before any BGR
    # number (lerobot_bgr_tools.base_gate); 0: no gate
    gate_episodes: int = 32
    # env type -> EnvConfig fields for its demos, calibration, gate and every variant (e.g. SO-101's
    # reset_posture); the demos' folder names them, so datasets made with other options are not reused
    env_options: dict[str, dict] = field(default_factory=dict)

    def env_options_of(self, env_type: str) -> dict:
        return dict(self.env_options.get(env_type, {}))

    def num_demos(self, env_type: str) -> int:
        return self.demos_by_task.get(env_type, self.demos)

    def num_base_steps(self, env_type: str) -> int:
        return self.base_steps_by_task.get(env_type, self.base_steps)

    def horizon_of(self, env_type: str) -> int:
        return self.horizon or TASKS[env_type].horizon


_MINMAX = (
    '--policy.normalization_mapping={"STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX", "VISUAL": "MEAN_STD"}'
)
_POINT_BASE = (
    "--policy.horizon=16",
    "--policy.n_action_steps=8",
    "--policy.n_obs_steps=2",
    "--policy.down_dims=[32,64,128]",
    "--policy.noise_scheduler_type=DDIM",
    "--policy.num_inference_steps=10",
    # lerobot-train replaces --optimizer.* with the policy's preset (use_policy_training_preset), so the base's
    # learning rate is the diffusion preset's 1e-4 (cosine, 500 warm-up steps); spelled out here
    "--policy.optimizer_lr=1e-4",
    _MINMAX,
)
_POINT_VALUE = (
    "--policy.value_inputs=state",
    "--policy.hidden_dims=[128,128]",
    "--policy.dropout=0.0",
    "--policy.optimizer_lr=1e-3",
)
# state-only Franka policies for CPU: the diffusion base reads proprio + privileged object state
# lr 1e-3, not the diffusion preset's 1e-4: on a CPU budget of a few thousand steps, 1e-4 left the base at 0.12
# success on CaddyGrasp-train (its gripper command chattered across 0, dropping the caddy); 1e-3 gave 0.56 at
# 2000 steps (16 matched train seeds each; benchmarks/base_sweep.py, results/earlier/README.md). Executing 12 of
# 16 predicted actions instead of 8 gave 0.31 with the same weights.
_FRANKA_STATE_BASE = (
    "--policy.horizon=16",
    "--policy.n_action_steps=8",
    "--policy.n_obs_steps=2",
    "--policy.down_dims=[64,128,256]",
    "--policy.noise_scheduler_type=DDIM",
    "--policy.num_inference_steps=10",
    "--policy.optimizer_lr=1e-3",
    _MINMAX,
)
_FRANKA_STATE_VALUE = (
    "--policy.value_inputs=state",
    "--policy.hidden_dims=[256,256]",
    "--policy.dropout=0.0",
    "--policy.optimizer_lr=1e-3",
)
# the paper's models: cameras through ResNet-18 (no downloadable weights here: trained from scratch), predict 24
# actions and execute 16; the value head reads the images
_PAPER_BASE = (
    "--policy.horizon=24",
    "--policy.n_action_steps=16",
    "--policy.n_obs_steps=2",
    "--policy.vision_backbone=resnet18",
    "--policy.crop_shape=[76,76]",
    "--policy.noise_scheduler_type=DDIM",
    "--policy.num_inference_steps=10",
)
_PAPER_VALUE = ("--policy.value_inputs=images",)


def _chunking(args: tuple[str, ...], *, horizon: int, n_action_steps: int) -> tuple[str, ...]:
    """``args`` with the diffusion base's chunk length and executed steps replaced."""
    kept = tuple(a for a in args if not a.startswith(("--policy.horizon=", "--policy.n_action_steps=")))
    return (f"--policy.horizon={horizon}", f"--policy.n_action_steps={n_action_steps}", *kept)


_SMOKE = dict(model_seeds=(0,), episodes=2, batch_size=2, calibration_episodes=2, gate_episodes=2)
# the Franka comparison: CaddyGrasp train/test and SimObjectLift train/test/adversarial, state-only policies
_FRANKA = Preset(
    {"bgr_caddy": ("train", "test"), "bgr_objectlift": ("train", "test", "adversarial")},
    demos=500,
    base_steps=20000,
    value_steps=4000,
    model_seeds=(0, 1, 2),
    episodes=100,  # the paper's 3 model seeds x 100 trials
    base_args=_FRANKA_STATE_BASE,
    value_args=_FRANKA_STATE_VALUE,
)
_POINT = Preset(
    {"bgr_point": ("train", "test")},
    demos=300,
    base_steps=6000,
    value_steps=2000,
    model_seeds=(0, 1, 2),
    episodes=100,
    base_args=_POINT_BASE,
    value_args=_POINT_VALUE,
)

# the peer envs: train and the hidden wall, state-only policies sized as the Franka ones
_PEERS = replace(
    _FRANKA,
    tasks={"bgr_so101": ("train", "test"), "bgr_fetch": ("train", "test")},
    demos=200,
    base_steps=3000,
    value_steps=800,
    model_seeds=(0,),
    episodes=16,
)

_STRONG = replace(
    _FRANKA,
    demos=500,
    base_steps=20000,
    value_steps=2000,
    model_seeds=(0, 1),
    episodes=64,
    calibration_episodes=64,
    gate_episodes=64,
    save_freq=2000,
    calibration_target_rate=0.2,  # pre-registered (benchmarks/results/strong/plan.md)
)

_STRONG_PEERS = replace(
    _STRONG,
    tasks={"bgr_so101": ("train", "test"), "bgr_fetch": ("train", "test")},
    model_seeds=(0,),
    calibration_target_rate=DEFAULT_FALSE_TRIGGER_RATE,
)

# SO-101 with the arm reset to the posture the peer's IK holds (reset_posture="settled"): from the peer's zero
# joints, BGR's retries started 1.35 rad from any demo's start and were cut before a grasp
# (benchmarks/results/strong_peers/README.md); new demos, base, value head and calibration, strong_peers' sizes
# (20k steps first; `_40k` trains on, the same --output, when the gate misses)
_SO101_SETTLED = replace(
    _STRONG_PEERS, tasks={"bgr_so101": ("train", "test")}, env_options={"bgr_so101": {"reset_posture": "settled"}}
)

PRESETS = {
    # plumbing only: minutes on a laptop CPU; the numbers mean nothing
    "smoke": replace(_POINT, tasks={"bgr_point": ("test",)}, demos=20, base_steps=40, value_steps=20, **_SMOKE),
    # the same plumbing on the robosuite tasks (a CI test): a few demos, a few steps, short episodes
    "smoke_franka": replace(
        _FRANKA,
        tasks={"bgr_caddy": ("test",), "bgr_objectlift": ("adversarial",)},
        demos=4,
        base_steps=10,
        value_steps=10,
        horizon=40,
        train_batch_size=8,
        **_SMOKE,
    ),
    # the same plumbing on the peer envs (a CI test)
    "smoke_peers": replace(
        _PEERS,
        tasks={"bgr_so101": ("test",), "bgr_fetch": ("test",)},
        demos=6,
        base_steps=10,
        value_steps=10,
        horizon=40,
        train_batch_size=8,
        **_SMOKE,
    ),
    # CPU-sized comparison on the peer envs (the SO-101 half measured: docs/results.md)
    "quick_peers": _PEERS,
    # CPU-sized comparison on PointGoals
    "quick_point": replace(_POINT, demos=120, base_steps=2000, value_steps=600, model_seeds=(0, 1), episodes=32),
    # CPU-sized comparison on the paper's simulated tasks (all five variants), one model seed; the end-to-end time
    # on 2 cores is in docs/results.md. CaddyGrasp's base trains 8000 steps: on the same 200 demos 3000 steps gave 0.56
    # bare success on train and BGR's retries rarely worked; 8000 gave 0.81 (benchmarks/results/earlier/README.md).
    # SimObjectLift's base stays at 3000 steps (0.94 on test). End to end: 83.0 min on 2 cores in one run; with
    # the conformal calibration about 87 (training as then, the rest measured again: docs/results.md).
    "quick": replace(
        _FRANKA,
        demos=200,
        base_steps=3000,
        base_steps_by_task={"bgr_caddy": 8000},
        value_steps=800,
        model_seeds=(0,),
        episodes=16,
    ),
    # a base worth wrapping, sized for the 2-core CPU machine: 500 demos per task, a 20k-step base (about 85 min
    # of lerobot-train here; it checkpoints every 2000 steps and a rerun resumes it), two model seeds. The base
    # must pass the base-quality gate (lerobot_bgr_tools.base_gate) before its BGR numbers mean anything; the
    # benchmark measures the gate first and labels results on a base below it. Differs from `full` in the model
    # seeds (2, not 3), the episodes (64 held-out start states per method, not 100), resumable training, the
    # value head's steps (scaled to 500 demos) and the calibration rollouts (64, not 32)
    "strong": _STRONG,
    # the strong base trained on to 40k steps (the gate's fallback when 20k misses it): run with the same
    # --output as `strong`, it resumes the 20k base (LeRobot's --resume; its cosine schedule restarts at the
    # 40k-step curve's midpoint) and reuses the demos and the value head
    "strong_40k": replace(_STRONG, base_steps=40000),
    # the same with the paper's chunking (predict 24 actions, execute 16), for the chunking comparison on the same
    # demos (the gate numbers of both are in benchmarks/results/strong/)
    "strong_paper_chunks": replace(_STRONG, base_args=_chunking(_FRANKA_STATE_BASE, horizon=24, n_action_steps=16)),
    # bases worth wrapping on the peer envs: strong's sizes (500 demos, a 20k-step resumable base, the gate before
    # any BGR number, 64 start states) on SO-101 and Fetch, one model seed, and the default false-trigger rate
    # (0.1) for the calibration, not strong's pre-registered 0.2
    "strong_peers": _STRONG_PEERS,
    # the peer bases trained on to 40k steps, the gate's fallback as strong_40k is strong's: run with the same
    # --output as `strong_peers`, it resumes the 20k base (LeRobot's --resume) and reuses the demos and the value
    # head (SO-101 at 20k: train success 0.58, single-attempt 0.42; benchmarks/results/strong_peers/)
    "strong_peers_40k": replace(_STRONG_PEERS, base_steps=40000),
    # SO-101 with the arm reset to the posture the peer's IK holds (reset_posture="settled"): from the peer's
    # zero joints, BGR's retries started 1.35 rad from any demo's start and were cut before a grasp
    # (benchmarks/results/strong_peers/README.md); new demos, base, value head and calibration, strong_peers'
    # sizes (20k steps first, the gate decides on 40k)
    "strong_so101_settled": _SO101_SETTLED,
    "strong_so101_settled_40k": replace(_SO101_SETTLED, base_steps=40000),
    # the strong preset's plumbing in minutes (a CI test): a few demos, a few steps with a resume, short episodes
    "smoke_strong": replace(
        _FRANKA,
        tasks={"bgr_caddy": ("test",)},
        demos=4,
        base_steps=6,
        value_steps=6,
        horizon=40,
        train_batch_size=8,
        save_freq=3,
        **_SMOKE,
    ),
    # PointGoals at the paper's scale of trials (3 model seeds x 100 start states)
    "full_point": _POINT,
    # state-only Franka comparison at the paper's scale of trials, for a bigger CPU box
    "full": _FRANKA,
    # the paper's setup: cameras, ResNet-18, chunks of 24/16, the paper's demo counts; meant for a GPU
    "paper": replace(
        _FRANKA,
        base_steps=100_000,
        value_steps=10_000,
        obs_type="pixels_state",
        base_args=_PAPER_BASE,
        value_args=_PAPER_VALUE,
        demos_by_task={"bgr_objectlift": 3600},
    ),
}


def select_model_seeds(preset: Preset, seeds: list[int] | None) -> Preset:
    """The preset restricted to model ``seeds``; a seed the preset lacks is an error."""
    if not seeds:
        return preset
    unknown = sorted(set(seeds) - set(preset.model_seeds))
    if unknown:
        raise SystemExit(f"--model-seeds: {unknown} not in this preset (it has: {list(preset.model_seeds)})")
    return replace(preset, model_seeds=tuple(s for s in preset.model_seeds if s in seeds))


def select_tasks(preset: Preset, tasks: list[str] | None) -> Preset:
    """The preset restricted to ``tasks`` (its own order kept); an env type the preset lacks is an error."""
    if not tasks:
        return preset
    unknown = sorted(set(tasks) - set(preset.tasks))
    if unknown:
        raise SystemExit(f"--tasks: {', '.join(unknown)} not in this preset (it has: {', '.join(preset.tasks)})")
    return replace(preset, tasks={t: v for t, v in preset.tasks.items() if t in tasks})


def select_variants(preset: Preset, variants: list[str] | None) -> Preset:
    """The preset with each task's variants restricted to ``variants`` (its own order kept); a variant no task of
    the preset has, or a task left with none, is an error."""
    if not variants:
        return preset
    have = {v for vs in preset.tasks.values() for v in vs}
    unknown = sorted(set(variants) - have)
    if unknown:
        raise SystemExit(f"--variants: {', '.join(unknown)} not in this run's tasks (they have: {sorted(have)})")
    kept = {t: tuple(v for v in vs if v in variants) for t, vs in preset.tasks.items()}
    if empty := [t for t, vs in kept.items() if not vs]:
        raise SystemExit(f"--variants: {', '.join(empty)} would keep none of its variants (use --tasks to drop it)")
    return replace(preset, tasks=kept)
