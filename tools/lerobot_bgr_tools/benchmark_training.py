"""Demos and ``lerobot-train`` runs for the benchmark and the scripts in ``benchmarks/``: where a run's models live,
training one policy type on a dataset (reused when its last checkpoint exists), and the preset's demos."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from lerobot_bgr_tools.benchmark_presets import Preset

# one DataLoader worker when there is a spare core: LeRobotDataset's delta-timestamp queries cost more than a
# diffusion update on CPU; on 2 cores one worker trains 2.30x faster than none, two only 2.05x
# (benchmarks/train_workers.py, docs/results.md)
_TRAIN_WORKERS = 1 if (os.cpu_count() or 1) > 1 else 0


def log_line(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def pretrained_dir(train_dir: Path) -> Path:
    """Where lerobot-train leaves the final ``pretrained_model`` of a run in ``train_dir``."""
    return train_dir / "checkpoints" / "last" / "pretrained_model"


def model_dir(out: Path, env_type: str, seed: int) -> Path:
    """A benchmark run's training directory for one task and model seed (``base/`` and ``value/`` inside)."""
    return out / "models" / env_type / f"seed{seed}"


def trained_checkpoints(out: Path, env_type: str, seed: int) -> tuple[Path, Path]:
    """The (base, value) checkpoints a finished benchmark run in ``out`` trained for one task and model seed."""
    mdir = model_dir(out, env_type, seed)
    return pretrained_dir(mdir / "base"), pretrained_dir(mdir / "value")


def trained_step(train_dir: Path) -> int | None:
    """The optimizer step of the last checkpoint of the run in ``train_dir``; None where that checkpoint keeps no
    training state (e.g. a committed ``pretrained_model`` only: taken as finished) or there is no checkpoint."""
    step_file = train_dir / "checkpoints" / "last" / "training_state" / "training_step.json"
    if not step_file.is_file():
        return None
    return int(json.loads(step_file.read_text())["step"])


def train_policy(
    policy_type: str,
    data: Path,
    out: Path,
    steps: int,
    seed: int,
    extra: tuple[str, ...],
    batch_size: int = 64,
    num_workers: int | None = None,
    save_freq: int | None = None,
) -> Path:
    """``lerobot-train`` one policy on ``data`` into ``out``; its log is ``out`` + ``.log``. ``num_workers``
    (DataLoader workers) defaults to one where there is a spare core.

    A finished run (its last checkpoint at ``steps``, or one that keeps no training state) is reused; a run
    trained past ``steps`` (e.g. ``strong`` after ``strong_40k`` continued it) stands in only with its checkpoint
    at exactly ``steps``, never with a longer-trained model. With
    ``save_freq`` the run checkpoints every ``save_freq`` steps, and a run that was stopped after one of them
    resumes from it with LeRobot's ``--resume`` (the optimizer, scheduler and RNG states come back; asking for
    more ``steps`` than a finished run had continues it). A run that died before its first checkpoint starts
    again from scratch."""
    ckpt = pretrained_dir(out)
    done = trained_step(out)
    if ckpt.is_dir() and done is not None and done > steps:
        exact = out / "checkpoints" / f"{steps:06d}" / "pretrained_model"
        if not exact.is_dir():
            raise SystemExit(
                f"{out} was trained to step {done}, past the {steps} asked, and keeps no checkpoint at step {steps}: "
                "run the preset that trained it, or give another --output"
            )
        log_line(f"using {exact} (step {steps} of a run trained on to step {done})")
        return exact
    if ckpt.is_dir() and (done is None or done >= steps):
        log_line(f"reusing {ckpt}" + (f" (step {done})" if done is not None else ""))
        return ckpt
    resume = ckpt.is_dir() and (ckpt / "train_config.json").is_file()
    if out.exists() and not resume:  # lerobot-train refuses an existing dir unless it resumes
        import shutil

        shutil.rmtree(out)
    run_args = [
        f"--steps={steps}",
        f"--num_workers={_TRAIN_WORKERS if num_workers is None else num_workers}",
        f"--log_freq={max(1, min(steps // 5, save_freq or steps))}",
        f"--save_freq={save_freq or steps}",
    ]
    if resume:  # everything else comes from the run's own train_config.json
        cmd = [
            sys.executable,
            "-m",
            "lerobot.scripts.lerobot_train",
            f"--config_path={ckpt / 'train_config.json'}",
            "--resume=true",
            *run_args,
        ]
        log_line(f"lerobot-train {policy_type}: resuming {out} at step {done} of {steps}")
        _run_train(cmd, policy_type, seed, out, append=True)
        return ckpt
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
        f"--batch_size={batch_size}",
        *run_args,
        "--env_eval_freq=0",
        "--wandb.enable=false",
        f"--seed={seed}",
        *extra,
    ]
    if policy_type == "diffusion":
        cmd += ["--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true"]
    log_line(f"lerobot-train {policy_type} ({steps} steps, seed {seed}) -> {out}")
    _run_train(cmd, policy_type, seed, out, append=False)
    return ckpt


def _run_train(cmd: list[str], policy_type: str, seed: int, out: Path, append: bool) -> None:
    """Run one ``lerobot-train`` command, its output in ``out`` + ``.log``, echoing its step lines as progress."""
    log_path = out.with_name(out.name + ".log")
    log_line(f"  log: {log_path}")
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a" if append else "w") as log:
        proc = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.PIPE, text=True, env=os.environ | {"OMP_NUM_THREADS": "1"}
        )
        for line in proc.stderr:  # lerobot logs to stderr; echo its periodic step lines as progress
            log.write(line)
            if " step:" in line:
                log_line(f"  {policy_type} seed {seed}: {line.strip().split(' step:', 1)[1][:90]}")
        proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"lerobot-train {policy_type} failed; see {log_path}:\n{log_path.read_text()[-4000:]}")


def collect_demos(preset: Preset, env_type: str, data_root: Path) -> Path:
    """The preset's expert demos of ``env_type``/train under ``data_root`` (reused when already collected)."""
    from lerobot_bgr_tools.collect import CollectRequest, collect

    demos = preset.num_demos(env_type)
    options = preset.env_options_of(env_type)
    named = "".join(f"_{k}-{v}" for k, v in sorted(options.items()))  # e.g. _reset_posture-settled
    data = data_root / f"{env_type}_train_{demos}_{preset.obs_type}{named}"
    log_line(f"demos: {demos} expert episodes of {env_type}/train -> {data}")
    collect(
        CollectRequest(
            env=env_type,
            episodes=demos,
            root=data,
            repo_id=f"local/{data.name}",
            obs_type=preset.obs_type,
            image_size=preset.image_size,
            env_options={k: str(v) for k, v in options.items()},
            workers=2,
            videos=preset.obs_type != "state",
        )
    )
    return data


def train_models(preset: Preset, env_type: str, data: Path, out: Path) -> dict[int, tuple[Path, Path]]:
    """``{model seed: (base checkpoint, value checkpoint)}``, trained with ``lerobot-train`` on ``data``."""
    models = {}
    for seed in preset.model_seeds:
        mdir = model_dir(out, env_type, seed)
        base_steps, batch = preset.num_base_steps(env_type), preset.train_batch_size
        models[seed] = (
            train_policy(
                "diffusion", data, mdir / "base", base_steps, seed, preset.base_args, batch, save_freq=preset.save_freq
            ),
            train_policy(
                "bgr_value",
                data,
                mdir / "value",
                preset.value_steps,
                seed,
                preset.value_args,
                batch,
                save_freq=preset.save_freq,
            ),  # fmt: skip
        )
    return models
