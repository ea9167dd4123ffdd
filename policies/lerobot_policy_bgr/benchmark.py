"""``lerobot-bgr benchmark``: demos -> lerobot-train (base + value) -> the paper's four methods on matched
seeds -> ``results.json``, a markdown table and figures.

Tasks: ``bgr_point`` (PointGoals, no simulator), ``bgr_caddy`` (CaddyGrasp) and ``bgr_objectlift``
(SimObjectLift). Each task's horizon is the paper's (policy steps; recovery excluded) unless a preset says
otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

METHODS = ("base", "interval", "bgr_no_skew", "bgr")


@dataclass(frozen=True)
class Task:
    """How the benchmark builds one env type: its EnvConfig, bgr geometry, collection obs and horizon."""

    config: str  # "module:EnvConfig class"
    geometry: str  # "module:BGR_GEOMETRY"
    horizon: int


TASKS = {
    "bgr_point": Task("lerobot_bgr_envs.configs:BGRPointEnv", "lerobot_bgr_envs.point:BGR_GEOMETRY", 150),
    "bgr_caddy": Task("lerobot_bgr_envs.configs:BGRCaddyEnv", "lerobot_bgr_envs.franka_env:BGR_GEOMETRY", 600),
    "bgr_objectlift": Task(
        "lerobot_bgr_envs.configs:BGRObjectLiftEnv", "lerobot_bgr_envs.franka_env:BGR_GEOMETRY", 400
    ),
}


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

    def num_demos(self, env_type: str) -> int:
        return self.demos_by_task.get(env_type, self.demos)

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
_FRANKA_STATE_BASE = (
    "--policy.horizon=16",
    "--policy.n_action_steps=8",
    "--policy.n_obs_steps=2",
    "--policy.down_dims=[64,128,256]",
    "--policy.noise_scheduler_type=DDIM",
    "--policy.num_inference_steps=10",
    "--policy.optimizer_lr=1e-4",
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

PRESETS = {
    # plumbing only: minutes on a laptop CPU; the numbers mean nothing
    "smoke": Preset(
        {"bgr_point": ("test",)},
        demos=20,
        base_steps=40,
        value_steps=20,
        model_seeds=(0,),
        episodes=2,
        batch_size=2,
        base_args=_POINT_BASE,
        value_args=_POINT_VALUE,
    ),
    # the same plumbing on the robosuite tasks (a CI test): a few demos, a few steps, short episodes
    "smoke_franka": Preset(
        {"bgr_caddy": ("test",), "bgr_objectlift": ("adversarial",)},
        demos=4,
        base_steps=10,
        value_steps=10,
        model_seeds=(0,),
        episodes=2,
        horizon=40,
        batch_size=2,
        base_args=_FRANKA_STATE_BASE,
        value_args=_FRANKA_STATE_VALUE,
        train_batch_size=8,
    ),
    # CPU-sized comparison on PointGoals
    "quick_point": Preset(
        {"bgr_point": ("train", "test")},
        demos=120,
        base_steps=2000,
        value_steps=600,
        model_seeds=(0, 1),
        episodes=32,
        base_args=_POINT_BASE,
        value_args=_POINT_VALUE,
    ),
    # CPU-sized comparison on the paper's simulated tasks, state-only policies
    "quick": Preset(
        {"bgr_caddy": ("train", "test"), "bgr_objectlift": ("test", "adversarial")},
        demos=200,
        base_steps=2000,
        value_steps=800,
        model_seeds=(0,),
        episodes=16,
        base_args=_FRANKA_STATE_BASE,
        value_args=_FRANKA_STATE_VALUE,
    ),
    # PointGoals at the paper's scale of trials (3 model seeds x 100 start states)
    "full_point": Preset(
        {"bgr_point": ("train", "test")},
        demos=300,
        base_steps=6000,
        value_steps=2000,
        model_seeds=(0, 1, 2),
        episodes=100,
        base_args=_POINT_BASE,
        value_args=_POINT_VALUE,
    ),
    # state-only Franka comparison at the paper's scale of trials, for a bigger CPU box
    "full": Preset(
        {"bgr_caddy": ("train", "test"), "bgr_objectlift": ("train", "test", "adversarial")},
        demos=500,
        base_steps=20000,
        value_steps=4000,
        model_seeds=(0, 1, 2),
        episodes=100,
        base_args=_FRANKA_STATE_BASE,
        value_args=_FRANKA_STATE_VALUE,
    ),
    # the paper's setup: cameras, ResNet-18, chunks of 24/16, the paper's demo counts; meant for a GPU
    "paper": Preset(
        {"bgr_caddy": ("train", "test"), "bgr_objectlift": ("train", "test", "adversarial")},
        demos=500,
        base_steps=100_000,
        value_steps=10_000,
        model_seeds=(0, 1, 2),
        episodes=100,
        obs_type="pixels_state",
        base_args=_PAPER_BASE,
        value_args=_PAPER_VALUE,
        demos_by_task={"bgr_objectlift": 3600},
    ),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", choices=sorted(PRESETS), default="smoke")
    parser.add_argument("--output", type=Path, required=True, help="working and results directory")
    parser.add_argument("--data-root", type=Path, default=None, help="reuse demo datasets under this directory")
    parser.add_argument("--eval-seed", type=int, default=100_000, help="first matched start-state seed")


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _train(
    policy_type: str, data: Path, out: Path, steps: int, seed: int, extra: tuple[str, ...], batch_size: int = 64
) -> Path:
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    if ckpt.is_dir():
        _log(f"reusing {ckpt}")
        return ckpt
    if out.exists():  # a run that died before its last checkpoint: lerobot-train refuses an existing dir
        import shutil

        shutil.rmtree(out)
    cmd = [
        sys.executable,
        "-m",
        "lerobot.scripts.lerobot_train",
        f"--policy.type={policy_type}",
        f"--dataset.repo_id=local/{data.name}",
        f"--dataset.root={data}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--output_dir={out}",
        f"--steps={steps}",
        f"--batch_size={batch_size}",
        "--num_workers=0",
        f"--log_freq={max(1, steps // 5)}",
        f"--save_freq={steps}",
        "--env_eval_freq=0",
        "--wandb.enable=false",
        f"--seed={seed}",
        *extra,
    ]
    if policy_type == "diffusion":
        cmd += ["--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true"]
    log_path = out.with_name(out.name + ".log")
    _log(f"lerobot-train {policy_type} ({steps} steps, seed {seed}) -> {out} (log: {log_path})")
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.PIPE, text=True, env=os.environ | {"OMP_NUM_THREADS": "1"}
        )
        for line in proc.stderr:  # lerobot logs to stderr; echo its periodic step lines as progress
            log.write(line)
            if " step:" in line:
                _log(f"  {policy_type} seed {seed}: {line.strip().split(' step:', 1)[1][:90]}")
        proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"lerobot-train {policy_type} failed; see {log_path}:\n{log_path.read_text()[-4000:]}")
    return ckpt


def _load(spec: str):
    import importlib

    module, name = spec.split(":")
    return getattr(importlib.import_module(module), name)


def _env_config(env_type: str, variant: str, preset: Preset):
    kw = {"task": variant}
    if preset.obs_type != "state":
        kw |= {"obs_type": preset.obs_type, "image_size": preset.image_size}
    return _load(TASKS[env_type].config)(**kw)


def _make_bgr(env_type: str, variant: str, base: Path, value: Path, mode: str, preset: Preset):
    from lerobot.configs.types import FeatureType
    from lerobot.envs.utils import env_to_policy_features

    from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig
    from lerobot_policy_bgr.bgr.modeling_bgr import BGRPolicy
    from lerobot_policy_bgr.bgr.processor_bgr import make_bgr_pre_post_processors

    feats = env_to_policy_features(_env_config(env_type, variant, preset))
    cfg = BGRConfig(
        device="cpu",
        base_policy_path=str(base),
        value_policy_path=str(value),
        mode=mode,
        input_features={k: v for k, v in feats.items() if v.type is not FeatureType.ACTION},
        output_features={k: v for k, v in feats.items() if v.type is FeatureType.ACTION},
        **(_load(TASKS[env_type].geometry) | preset.bgr_args),
    )
    pre, post = make_bgr_pre_post_processors(cfg)
    return BGRPolicy(cfg), pre, post


def _make_env(env_type: str, variant: str, preset: Preset):
    """The env without gym's TimeLimit: the horizon counts policy steps only (recovery excluded, as the paper)."""
    import gymnasium as gym

    cfg = _env_config(env_type, variant, preset)
    kwargs = {k: v for k, v in cfg.gym_kwargs.items() if k != "max_episode_steps"}
    cls = _load(gym.spec(cfg.gym_id).entry_point)
    return lambda: cls(**kwargs)


def run(args: argparse.Namespace) -> dict:
    import torch

    from lerobot_bgr_envs.collect import run as collect
    from lerobot_policy_bgr.benchmark_report import write_report
    from lerobot_policy_bgr.evaluate import evaluate, summarize

    torch.set_num_threads(1)
    preset = PRESETS[args.preset]
    out: Path = args.output
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    metrics = (
        "success",
        "time_to_success",
        "time_to_success_with_recovery",
        "recoveries",
        "detection_delay",
        "unflagged_triggers",
    )
    results: dict = {
        "preset": args.preset,
        **{m: {} for m in metrics},
        "episodes": {},
        "config": {k: str(v) for k, v in vars(preset).items()},
    }
    traces = {}
    for env_type, variants in preset.tasks.items():
        demos, horizon = preset.num_demos(env_type), preset.horizon_of(env_type)
        data = (args.data_root or out / "data") / f"{env_type}_train_{demos}_{preset.obs_type}"
        _log(f"demos: {demos} expert episodes of {env_type}/train -> {data}")
        collect(
            argparse.Namespace(
                env=env_type,
                task="train",
                episodes=demos,
                root=data,
                repo_id=f"local/{data.name}",
                obs_type=preset.obs_type,
                image_size=preset.image_size,
                workers=2,
                seed=0,
                no_videos=preset.obs_type == "state",
                push_to_hub=False,
                keep_shards=False,
            )
        )
        models = {}
        for seed in preset.model_seeds:
            mdir = out / "models" / env_type / f"seed{seed}"
            models[seed] = (
                _train(
                    "diffusion", data, mdir / "base", preset.base_steps, seed, preset.base_args, preset.train_batch_size
                ),
                _train(
                    "bgr_value",
                    data,
                    mdir / "value",
                    preset.value_steps,
                    seed,
                    preset.value_args,
                    preset.train_batch_size,
                ),
            )
        eval_seeds = list(range(args.eval_seed, args.eval_seed + preset.episodes))
        for variant in variants:
            key = f"{env_type}/{variant}"
            for metric in metrics:
                results[metric][key] = {}
            results["episodes"][key] = {}
            for method in METHODS:
                per_model = []
                for seed, (base, value) in models.items():
                    torch.manual_seed(seed)
                    policy, pre, post = _make_bgr(env_type, variant, base, value, method, preset)
                    outcomes = evaluate(
                        policy,
                        pre,
                        post,
                        _make_env(env_type, variant, preset),
                        eval_seeds,
                        horizon=horizon,
                        batch_size=preset.batch_size,
                        desc=f"{key} {method} model {seed}",
                    )
                    per_model.append(outcomes)
                    if method == "bgr" and seed == preset.model_seeds[0]:
                        # the last batch's records, cut where each episode ended (finished envs keep stepping)
                        ends = [o.steps for o in outcomes[-preset.batch_size :]][-len(policy.controller.recoveries) :]
                        traces[key] = [r.to_dict() for r in policy.telemetry if r.step < ends[r.env_index]]
                summary = summarize(per_model, horizon)
                for metric, value in summary.items():
                    results[metric][key][method] = value
                results["episodes"][key][method] = [[o.to_dict() for o in m] for m in per_model]
                s = summary["success"]
                _log(
                    f"{key:>16} {method:>11}: success {s['mean']:.2f} ± {s['std']:.2f} "
                    f"({s['n_episodes']} episodes, {s['n_models']} models)"
                )
            lengths = json.loads((data / "meta" / "info.json").read_text())
            results.setdefault("expert_mean_length", {})[env_type] = lengths["total_frames"] / lengths["total_episodes"]
        results["wall_s"] = round(time.time() - t0, 1)
        write_report(results, traces, out)  # after each task: a long run shows (and keeps) what it has so far
        _log(f"{env_type} done; results so far in {out / 'results.md'}")
    results["wall_s"] = round(time.time() - t0, 1)
    write_report(results, traces, out)
    _log(f"wrote {out / 'results.json'}, {out / 'results.md'} and figures in {time.time() - t0:.0f} s")
    return results
