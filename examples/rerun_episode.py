"""Record one BGR episode that triggers, recovers and retries into a rerun file, from a benchmark run's models.

    python examples/rerun_episode.py --bench outputs/bench_quick --env bgr_caddy --variant test \
        --out episode.rrd

Tries the benchmark's matched start states (those where its bgr episode retried and succeeded first) and keeps the
first episode with at least one trigger that then succeeds (``--allow-failure``: else the last one that
triggered). The recording holds what the bgr policy logs (value distribution, progress test, triggers, candidate
chunks and the chosen one, avoidance points) plus the env's camera frame every ``--frame-every`` steps. Open it
with ``rerun <file.rrd>``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import rerun as rr
import torch
from lerobot.envs.utils import preprocess_observation

from lerobot_bgr_tools.benchmark_jobs import preset_obs
from lerobot_bgr_tools.benchmark_presets import PRESETS
from lerobot_bgr_tools.benchmark_training import trained_checkpoints
from lerobot_bgr_tools.factory import make_bgr_policy, make_env_fn


def episode(policy, pre, post, env, seed: int, horizon: int, frame_every: int) -> tuple[bool, int]:
    obs, _ = env.reset(seed=seed)
    policy.reset()
    policy_steps = 0
    for step in range(3 * horizon):
        batch = preprocess_observation({k: (np.asarray(v)[None] if k != "pixels" else v) for k, v in obs.items()})
        batch["task"] = [""]
        with torch.inference_mode():
            action = post(policy.select_action(pre(batch))).numpy()[0]
        if step % frame_every == 0:
            rr.set_time("step", sequence=step)
            rr.log("env0/camera/agentview", rr.Image(env.render()))
        record = policy.telemetry[-1]  # what BGR decided at this step (one env)
        obs, _, terminated, _, info = env.step(action)
        policy_steps += not record.recovering
        if info["is_success"] or terminated or policy_steps >= horizon:
            break
    return bool(info["is_success"]), sum(r.triggered for r in policy.telemetry)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench", type=Path, required=True, help="a `lerobot-bgr benchmark` output directory")
    parser.add_argument("--env", default="bgr_caddy")
    parser.add_argument("--variant", default="test")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--tries", type=int, default=16)
    parser.add_argument("--frame-every", type=int, default=2, help="log the camera every n steps (file size)")
    parser.add_argument(
        "--allow-failure", action="store_true", help="if no try succeeds, keep the last one that triggered"
    )
    args = parser.parse_args()
    results = json.loads((args.bench / "results.json").read_text())
    preset = PRESETS[results["preset"]]
    seed0 = preset.model_seeds[0]
    base, value = trained_checkpoints(args.bench, args.env, seed0)
    for part in (base, value):
        if not (part / "config.json").is_file():
            raise FileNotFoundError(f"no trained checkpoint at {part}; run the benchmark with --output {args.bench}")
    key = f"{args.env}/{args.variant}"
    start_states = results["success"][key]["bgr"]["seeds"]
    # first the start states where the benchmark's bgr episode triggered and then succeeded; a single-env rollout
    # draws different diffusion noise than the benchmark's batch of envs, so this raises the odds, no more
    bench = {e["seed"]: e for e in results["episodes"][key]["bgr"][0]}
    start_states.sort(key=lambda s: not (bench[s]["success"] and bench[s]["recoveries"] > 0))
    # the progress_ratio the benchmark calibrated for this model (absent in runs without calibration: the paper's 1)
    calibrated = results.get("calibration", {}).get(args.env, {}).get(str(seed0))
    overrides = {"progress_ratio": calibrated["progress_ratio"]} if calibrated else {}
    print(f"progress_ratio {overrides.get('progress_ratio', 1.0):.3f}")
    torch.set_num_threads(1)
    for seed in start_states[: args.tries]:
        torch.manual_seed(seed0)
        policy, pre, post = make_bgr_policy(
            args.env, args.variant, base, value, "bgr", preset.bgr_args, overrides, **preset_obs(preset)
        )
        policy.config.rerun = f"save:{args.out}"
        env = make_env_fn(args.env, args.variant, **preset_obs(preset))()
        success, triggers = episode(policy, pre, post, env, seed, preset.horizon_of(args.env), args.frame_every)
        env.close()
        rr.disconnect()
        print(f"start state {seed}: success={success}, triggers={triggers}")
        if success and triggers:
            print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)")
            return
    if args.allow_failure and triggers:
        print(f"no try succeeded; kept start state {seed} ({triggers} triggers, no success) in {args.out}")
        return
    raise SystemExit(f"none of {args.tries} start states gave a triggered-then-successful episode; try --tries")


if __name__ == "__main__":
    main()
