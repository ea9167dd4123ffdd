"""Which CaddyGrasp affordance a benchmark's base policy goes for from one start state, under different noise.

Skew (and any retry) can only pick among strategies the base samples. This runs the trained base alone from each
``--start-states`` entry once per diffusion-noise seed (torch seeds 0..n-1, single env) until it first closes the
gripper, and counts the affordance horizontally nearest the end effector then (in the caddy's frame).

    python benchmarks/base_diversity.py --bench /tmp/bq7/quick --variant test \
        --start-states 100000,100005,100009,100014,100003,100012 --noise-seeds 8
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from lerobot.envs.utils import preprocess_observation
from tqdm import tqdm

from lerobot_bgr_envs.caddy_geometry import DEFAULT_BLOCKED, nearest_affordance, to_caddy_frame
from lerobot_bgr_tools.benchmark_jobs import preset_obs
from lerobot_bgr_tools.benchmark_presets import PRESETS
from lerobot_bgr_tools.benchmark_training import trained_checkpoints
from lerobot_bgr_tools.factory import make_bgr_policy, make_env_fn


def first_grasp_affordance(policy, pre, post, env, start_state: int, max_steps: int) -> str | None:
    """The affordance nearest the end effector when the base first closes its gripper; None if it never does."""
    obs, _ = env.reset(seed=start_state)
    policy.reset()
    caddy = obs["environment_state"]
    for _ in range(max_steps):
        batch = preprocess_observation({k: np.asarray(v)[None] for k, v in obs.items()})
        batch["task"] = [""]
        with torch.inference_mode():
            action = post(policy.select_action(pre(batch))).numpy()[0]
        obs, _, terminated, _, info = env.step(action)
        if action[6] > 0 or info["is_success"]:
            return nearest_affordance(to_caddy_frame(caddy, obs["agent_pos"]))
        if terminated:
            break
    return None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bench", type=Path, required=True, help="a finished `lerobot-bgr benchmark` output directory")
    p.add_argument("--variant", default="test")
    p.add_argument("--start-states", default="100000,100001,100002,100003", help="comma-separated env seeds")
    p.add_argument("--noise-seeds", type=int, default=8)
    p.add_argument("--max-steps", type=int, default=200, help="give up on a rollout that never closes the gripper")
    p.add_argument("--model-seed", type=int, default=0)
    args = p.parse_args()
    results = json.loads((args.bench / "results.json").read_text()) if (args.bench / "results.json").is_file() else {}
    preset = PRESETS[results.get("preset", "quick")]
    base, value = trained_checkpoints(args.bench, "bgr_caddy", args.model_seed)
    if not (base / "config.json").is_file():
        raise SystemExit(f"no trained CaddyGrasp base at {base}; run the benchmark with --output {args.bench}")
    torch.set_num_threads(1)
    with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints a line per weights file
        policy, pre, post = make_bgr_policy(
            "bgr_caddy", args.variant, base, value, "base", preset.bgr_args, **preset_obs(preset)
        )
    env = make_env_fn("bgr_caddy", args.variant, **preset_obs(preset))()
    blocked = set(DEFAULT_BLOCKED) if args.variant == "test" else set()
    total: Counter = Counter()
    states = [int(s) for s in args.start_states.split(",")]
    with tqdm(total=len(states) * args.noise_seeds, desc="base rollouts") as bar:
        for start in states:
            picks: Counter = Counter()
            for noise in range(args.noise_seeds):
                torch.manual_seed(noise)
                picks[first_grasp_affordance(policy, pre, post, env, start, args.max_steps)] += 1
                bar.update()
            tqdm.write(f"start state {start}: {dict(picks)}")
            total += picks
    env.close()
    n_blocked = sum(v for k, v in total.items() if k in blocked)
    n_none, n = total.get(None, 0), sum(total.values())
    print(
        f"{n} rollouts: blocked affordance {n_blocked}, free {n - n_blocked - n_none}, no grasp within "
        f"{args.max_steps} steps {n_none}; by affordance {dict(total)}"
    )


if __name__ == "__main__":
    main()
