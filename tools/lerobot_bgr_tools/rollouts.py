"""``lerobot-bgr record-rollouts``: the base policy's own rollouts as a LeRobotDataset, failures kept.

The paper trains its value head on expert demos only, so nothing it sees looks like a failed grasp and
``V`` can read high progress over an empty lift. A failure-aware head (``--policy.learn_from_failures=true``
of ``bgr_value``) also learns from the base's failed attempts; this tool records them. Every rollout is kept,
success or not, with LeRobot's ``next.reward`` column (1 on the step that succeeded), so a reader can tell
successful episodes from failed ones. ``--merge-with`` a demo dataset writes the training set for such a head:
the demos (marked successful at their last frame) and the rollouts, merged with LeRobot's ``merge_datasets``.

Record on the ``train`` variant only: rollouts on ``test`` would show the value head the hidden perturbation
it is meant to be evaluated on.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from lerobot_bgr_envs.tasks import TASKS

    parser.add_argument("--base", required=True, help="trained diffusion checkpoint (pretrained_model dir)")
    parser.add_argument("--value", required=True, help="its bgr_value checkpoint (gives bgr its settings; unused)")
    parser.add_argument("--env", required=True, choices=sorted(TASKS), help="env type")
    parser.add_argument("--variant", default="train", help="env variant to roll out on (default: train)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (rollouts/, outcomes.json)")
    parser.add_argument("--episodes", type=int, default=64, help="rollouts, one per start-state seed")
    parser.add_argument("--seed", type=int, default=300_000, help="first start-state seed (keep it off eval seeds)")
    parser.add_argument("--horizon", type=int, default=None, help="policy steps per rollout (default: the task's)")
    parser.add_argument("--merge-with", type=Path, default=None, help="a demo dataset root to merge the rollouts with")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument(
        "--env-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an EnvConfig field of the env, repeatable (e.g. reset_posture=settled for bgr_so101)",
    )


def run(args: argparse.Namespace) -> dict:
    """``lerobot-bgr record-rollouts``: the parsed flags passed to :func:`record_rollouts`."""
    from lerobot_bgr_tools.env_options import parse_env_options
    from lerobot_bgr_tools.factory import env_config

    try:  # the env's config names an unknown field or a rejected value before anything loads
        env_options = parse_env_options(args.env_option)
        env_config(args.env, args.variant, **env_options)
    except ValueError as err:
        raise SystemExit(f"--env-option: {err}") from None
    return record_rollouts(
        args.base, args.value, args.env, args.out, variant=args.variant, episodes=args.episodes, seed=args.seed,
        horizon=args.horizon, merge_with=args.merge_with, batch_size=args.batch_size,
        env_options=env_options,
    )  # fmt: skip


def record_rollouts(
    base: str,
    value: str,
    env: str,
    out: Path,
    *,
    variant: str = "train",
    episodes: int = 64,
    seed: int = 300_000,
    horizon: int | None = None,
    merge_with: Path | None = None,
    batch_size: int = 8,
    env_options: dict | None = None,
) -> dict:
    """Roll the bare ``base`` out once per seed on ``env``'s ``variant`` and write every episode to
    ``out / "rollouts"`` (a LeRobotDataset with ``next.reward``); with ``merge_with``, also
    ``out / "demos_and_rollouts"`` (:func:`merge_demos_and_rollouts`). Returns (and writes to
    ``out / "outcomes.json"``) the seeds and which succeeded. ``env_options``: EnvConfig fields of the env (e.g.
    SO-101's ``reset_posture``), as the base's demos were recorded."""
    import torch

    from lerobot_bgr_envs.recording import dataset_features, write_episodes
    from lerobot_bgr_envs.tasks import TASKS
    from lerobot_bgr_tools.collect import quiet_datasets
    from lerobot_bgr_tools.evaluate import evaluate
    from lerobot_bgr_tools.factory import make_bgr_policy, make_env_fn, policy_config, trained_obs

    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    if (out / "rollouts").exists():
        raise FileExistsError(f"{out / 'rollouts'} exists: choose another --out or remove it")
    if merge_with is not None and not (merge_with / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"--merge-with {merge_with} is not a LeRobot dataset root (no meta/info.json)")
    torch.set_num_threads(1)
    quiet_datasets()
    obs = trained_obs(policy_config(base))
    with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints a line per weights file
        policy, pre, post = make_bgr_policy(env, variant, base, value, "base", **obs)
    env_options = dict(env_options or {})
    make_env = make_env_fn(env, variant, **obs, **env_options)
    probe = make_env()
    features = dataset_features(
        probe.observation_space, probe.action_space.shape[0], use_videos=False,
        action_names=getattr(probe, "action_names", None), reward=True,
    )  # fmt: skip
    fps, task = int(probe.metadata.get("render_fps", 20)), getattr(probe, "task_description", "task")
    probe.close()
    frames: list = []
    seeds = list(range(seed, seed + episodes))
    torch.manual_seed(0)
    outcomes = evaluate(
        policy, pre, post, make_env, seeds, horizon=horizon or TASKS[env].horizon, batch_size=batch_size,
        desc=f"{env}/{variant} base rollouts", episode_frames=frames,
    )  # fmt: skip
    write_episodes(frames, out / "rollouts", f"local/{env}_{variant}_rollouts", features, fps=fps, task=task)
    record = {
        "env": env, "variant": variant, "env_options": env_options, "base": str(base), "seeds": seeds,
        "success": [o.success for o in outcomes], "steps": [o.steps for o in outcomes],
        "first_failure_step": [o.first_failure_step for o in outcomes],
        "success_rate": sum(o.success for o in outcomes) / len(outcomes),
    }  # fmt: skip
    if merge_with is not None:
        merged = merge_demos_and_rollouts(merge_with, out / "rollouts", out / "demos_and_rollouts")
        record["merged"] = str(merged)
    (out / "outcomes.json").write_text(json.dumps(record, indent=1))
    print(f"{sum(record['success'])}/{len(seeds)} rollouts succeeded; wrote {out / 'rollouts'}")
    return record


def mark_demo_successes(demos: Path, out: Path):
    """A copy of an expert-demo dataset with ``next.reward`` added: 1 on each episode's last frame, 0 elsewhere
    (the recorder keeps successful demos only, each ending at its success step). LeRobot's ``add_features``."""
    import numpy as np
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.dataset_tools import add_features
    from lerobot.utils.constants import REWARD

    from lerobot_bgr_envs.recording import REWARD_FEATURE, video_backend

    ds = LeRobotDataset(f"local/{demos.name}", root=demos, video_backend=video_backend())
    if REWARD in ds.meta.features:
        raise ValueError(f"{demos} already has {REWARD}: merge it as it is")
    ends = np.asarray(ds.meta.episodes["dataset_from_index"]) + np.asarray(ds.meta.episodes["length"]) - 1
    reward = np.zeros((ds.meta.total_frames, 1), np.float32)
    reward[ends] = 1.0
    return add_features(ds, {REWARD: (reward, dict(REWARD_FEATURE))}, output_dir=out, repo_id=f"local/{out.name}")


def merge_demos_and_rollouts(demos: Path, rollouts: Path, out: Path) -> Path:
    """``out``: the demos (successes marked, :func:`mark_demo_successes`) followed by the rollouts, one
    LeRobotDataset (LeRobot's ``merge_datasets``; the features must agree apart from ``next.reward``)."""
    import shutil

    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.dataset_tools import merge_datasets
    from lerobot.utils.constants import REWARD

    from lerobot_bgr_envs.recording import quiet_backend_probe, video_backend

    roll = LeRobotDataset(f"local/{rollouts.name}", root=rollouts, video_backend=video_backend())
    demo = LeRobotDataset(f"local/{demos.name}", root=demos, video_backend=video_backend())
    demo_meta = demo.meta

    def shape(meta, key):
        return (meta.features.get(key) or {}).get("shape")

    keys = (set(roll.meta.features) | set(demo_meta.features)) - {REWARD}
    mismatch = sorted(k for k in keys if shape(roll.meta, k) != shape(demo_meta, k))
    if mismatch:
        raise ValueError(f"the demos at {demos} and the rollouts at {rollouts} differ in features {mismatch}")
    tmp = out.with_name(out.name + ".marked")
    shutil.rmtree(tmp, ignore_errors=True)
    marked = mark_demo_successes(demos, tmp) if REWARD not in demo_meta.features else None
    source = marked or demo
    with quiet_backend_probe():  # merge_datasets opens datasets without a backend: LeRobot probes torchcodec
        merge_datasets([source, roll], output_repo_id=f"local/{out.name}", output_dir=out)
    shutil.rmtree(tmp, ignore_errors=True)
    return out


def load_rollouts(folder: Path) -> tuple[object, dict]:
    """A :func:`record_rollouts` output: its LeRobotDataset and its ``outcomes.json`` (episode ``i`` is start
    state ``seeds[i]``)."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_bgr_envs.recording import video_backend

    folder = Path(folder)
    if not (folder / "outcomes.json").is_file() or not (folder / "rollouts" / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{folder} is not a record-rollouts output (outcomes.json and rollouts/)")
    outcomes = json.loads((folder / "outcomes.json").read_text())
    ds = LeRobotDataset(f"local/{folder.name}", root=folder / "rollouts", video_backend=video_backend())
    if ds.meta.total_episodes != len(outcomes["seeds"]):
        raise ValueError(f"{folder}: {ds.meta.total_episodes} episodes for {len(outcomes['seeds'])} seeds")
    return ds, outcomes


def rollout_traces(value: Path, dataset) -> tuple[list, float | None]:
    """The ``bgr_value`` head at ``value`` read over every frame of a rollouts ``dataset``: one ``[T, B]``
    distribution per episode (in episode order, as the policy reads them online) and the head's demo rate."""
    import torch

    from lerobot_bgr_tools.value_report import load_value_head, predict_episodes

    policy, pre = load_value_head(Path(value))
    with torch.no_grad():
        eps = predict_episodes(policy, pre, dataset)
    return [eps[i].probs for i in sorted(eps)], policy.config.expected_progress_per_step


def episode_arrays(dataset) -> list[tuple[object, object]]:
    """Per episode of a rollouts ``dataset`` (in episode order, as :func:`rollout_traces`): its raw actions
    ``[T, A]`` and observed states ``[T, S]`` (``observation.state``), as numpy float64 arrays."""
    import numpy as np

    acts = np.asarray(dataset.hf_dataset["action"], np.float64)
    states = np.asarray(dataset.hf_dataset["observation.state"], np.float64)
    ep = np.asarray(dataset.hf_dataset["episode_index"])
    return [(acts[ep == i], states[ep == i]) for i in sorted(set(ep.tolist()))]
