"""Env steps/s of CaddyGrasp and SimObjectLift with and without cameras, and expert demos/min per core.

    OMP_NUM_THREADS=1 python benchmarks/env_throughput.py [--steps 200] [--episodes 5] [--image-size 84]

The baseline measured in the same run is the state-only env (no rendering): the camera rows print their
cost as a ratio to it, and with robosuite's stock renderer (``cheap_render=False``: MSAA and reflections on)
to show what the cheap-render default saves. Demo throughput runs the scripted expert with 2 cameras as
``lerobot-bgr collect`` does (frame copies included, dataset writing excluded).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from lerobot_bgr_envs.caddy import CaddyGraspEnv
from lerobot_bgr_envs.experts import CaddyExpert, ObjectLiftExpert
from lerobot_bgr_envs.objectlift import SimObjectLiftEnv

ENVS = {"bgr_caddy": (CaddyGraspEnv, CaddyExpert), "bgr_objectlift": (SimObjectLiftEnv, ObjectLiftExpert)}


def step_rate(cls, obs_type: str, steps: int, image_size: int, cheap: bool = True) -> float:
    env = cls("train", obs_type=obs_type, image_size=image_size, cheap_render=cheap)
    obs, _ = env.reset(seed=0)
    hold = np.concatenate([obs["agent_pos"][:6], [-1.0]]).astype(np.float32)
    for _ in range(5):
        env.step(hold)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(hold)
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def demos_per_minute(cls, expert_cls, episodes: int, image_size: int) -> tuple[float, float]:
    env = cls("train", obs_type="pixels_state", image_size=image_size)
    kept, t0 = 0, time.perf_counter()
    for seed in range(episodes):
        env.reset(seed=seed)
        expert = expert_cls(env, np.random.default_rng(seed))
        frames = []
        for _ in range(250):
            obs, _, terminated, _, info = env.step(expert.act())
            frames.append(obs)
            if terminated:
                kept += bool(info["is_success"])
                break
    minutes = (time.perf_counter() - t0) / 60
    env.close()
    return episodes / minutes, kept / episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--image-size", type=int, default=84)
    args = parser.parse_args()
    n = args.image_size
    print(f"| env | state only (steps/s) | 2 cams {n}² cheap | ratio | 2 cams {n}² stock | ratio | demos/min/core |")
    print("|---|---|---|---|---|---|---|")
    for name, (cls, expert) in ENVS.items():
        base = step_rate(cls, "state", args.steps, n)
        cheap = step_rate(cls, "pixels_state", args.steps, n)
        stock = step_rate(cls, "pixels_state", args.steps // 2, n, cheap=False)
        demos, ok = demos_per_minute(cls, expert, args.episodes, n)
        print(
            f"| {name} | {base:.0f} | {cheap:.1f} | {base / cheap:.1f}x slower | {stock:.1f} | "
            f"{base / stock:.1f}x slower | {demos:.1f} (expert success {ok:.0%}) |"
        )


if __name__ == "__main__":
    main()
