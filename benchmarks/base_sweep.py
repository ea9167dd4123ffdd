"""Train one diffusion base with overridden lerobot-train flags and report its bare success on matched seeds.

This is how the ``quick`` preset's base settings were chosen (benchmarks/results/earlier/README.md): the
benchmark's own training and rollout code, one setting at a time, so a change of base can be judged before a
90-minute benchmark run. Example (the demos of an earlier ``quick`` run; two settings in parallel, one core each)::

    python benchmarks/base_sweep.py --data /tmp/bq/quick/data/bgr_caddy_train_200_state --out /tmp/sweep/lr1e-3 \\
        --steps 2000 -- --policy.optimizer_lr=1e-3

``--`` starts the lerobot-train flags that replace the preset's (same flag name) or are added to them. An ``--out``
that already holds a checkpoint is reused as it is, flags included: give each setting its own ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from lerobot_bgr_tools.benchmark_jobs import preset_obs
from lerobot_bgr_tools.benchmark_presets import PRESETS
from lerobot_bgr_tools.benchmark_training import train_policy
from lerobot_bgr_tools.evaluate import evaluate
from lerobot_bgr_tools.factory import make_bgr_policy, make_env_fn


def _merge(preset_args: tuple[str, ...], overrides: list[str]) -> tuple[str, ...]:
    names = {o.split("=", 1)[0] for o in overrides}
    return tuple(a for a in preset_args if a.split("=", 1)[0] not in names) + tuple(overrides)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True, help="a demo dataset root (lerobot-bgr collect)")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--env", default="bgr_caddy", choices=["bgr_caddy", "bgr_objectlift"])
    parser.add_argument("--variants", nargs="+", default=["train", "test"])
    parser.add_argument("--preset", default="quick", help="the preset whose base flags are the starting point")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--eval-seed", type=int, default=100_000)
    parser.add_argument("overrides", nargs="*", help="lerobot-train flags, after --")
    args = parser.parse_args()

    torch.set_num_threads(1)
    preset = PRESETS[args.preset]
    train_args = _merge(preset.base_args, args.overrides)
    base = train_policy("diffusion", args.data, args.out / "base", args.steps, 0, train_args, 64)
    # the bare base policy ("base" mode) needs no value head; a 1-step one only fills the wrapper's slot
    value = train_policy("bgr_value", args.data, args.out / "value", 1, 0, preset.value_args, 8)
    seeds = list(range(args.eval_seed, args.eval_seed + args.episodes))
    report = {"flags": list(train_args), "steps": args.steps, "seeds": seeds, "success": {}}
    for variant in args.variants:
        torch.manual_seed(0)
        policy, pre, post = make_bgr_policy(
            args.env, variant, base, value, "base", preset.bgr_args, **preset_obs(preset)
        )
        env = make_env_fn(args.env, variant, **preset_obs(preset))
        outcomes = evaluate(policy, pre, post, env, seeds, horizon=preset.horizon_of(args.env), desc=variant)
        report["success"][variant] = sum(o.success for o in outcomes) / len(outcomes)
        print(f"{args.env}/{variant}: base success {report['success'][variant]:.2f} over {len(seeds)} seeds")
    (args.out / "sweep.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
