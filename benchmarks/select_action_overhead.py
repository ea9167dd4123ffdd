"""Per-step cost of the ``bgr`` policy against the bare diffusion policy, all settings in one run.

    OMP_NUM_THREADS=1 python benchmarks/select_action_overhead.py [--steps 32] [--out benchmarks/results/overhead]

Sub-policies have random weights (timing does not depend on training) and are built on a few PointGoals demos:
``state`` is a state-only diffusion (UNet 64-128-256) with an MLP value head; ``pixels`` adds one 84x84 camera,
one ResNet-18 (GroupNorm) in both the diffusion and the value head. Horizon 16, 8 executed actions per chunk, the
base's sampler DDIM-10 and DDPM-100. For 1 and 8 envs it times ``select_action`` of the bare diffusion, then of
bgr before any failure (value head + monitor, one chunk) and after failures (every env holds an avoidance point,
so each chunk boundary samples N chunks per env; N = 1, 3, 10), for the cost options of
``docs/decisions.md`` ("Cost per step"): ``value_stride`` (score every s-th step), a value head on 48x48
images (``--policy.value.resize_shape``) and ``encode_once=false`` (today's repeated rows, for comparison).

Per setting: mean, p95 and max ms per control step over all timed steps (chunk boundaries included: the spike
the mean hides), the ratio of the means to the bare policy of the same obs / sampler / env count, measured in
the same run, and bgr's time split into value head, monitor, sampling and skew. Writes ``overhead.json`` (every
number, with the machine) and ``overhead.md`` (the table) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

from lerobot_bgr_envs.point import PointGoalsEnv, PointGoalsExpert
from lerobot_bgr_envs.recording import record_demos
from lerobot_policy_bgr.factory import make_bgr_policy
from lerobot_policy_bgr.small_models import make_checkpoint, state_value_config, tiny_diffusion_config

BUDGET_MS = 50.0  # one step of 20 Hz control


def observations(n: int, pixels: bool, rng) -> dict:
    env = PointGoalsEnv(obs_type="pixels_state" if pixels else "state", image_size=84)
    batch = {
        "observation.state": torch.from_numpy(rng.uniform(-0.5, 0.5, (n, 2)).astype(np.float32)),
        "observation.environment_state": torch.from_numpy(np.repeat(env.goals.flatten()[None], n, 0)),
    }
    if pixels:
        batch["observation.images.top"] = torch.rand(n, 3, 84, 84)
    return batch


class Timers:
    """Wraps bound methods to add up their wall time under a name."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)

    def wrap(self, obj, attr: str, name: str) -> None:
        fn = getattr(obj, attr)

        def timed(*a, **k):
            t0 = time.perf_counter()
            out = fn(*a, **k)
            self.total[name] += time.perf_counter() - t0
            return out

        setattr(obj, attr, timed)


def time_steps(step_fn, steps: int, repeats: int) -> np.ndarray:
    """Milliseconds of each of ``repeats x steps`` control steps, after one warm-up chunk."""
    for _ in range(8):
        step_fn()
    out = []
    for _ in range(repeats * steps):
        t0 = time.perf_counter()
        step_fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return np.asarray(out)


def summary(ms: np.ndarray) -> dict:
    return {"mean": float(ms.mean()), "p95": float(np.percentile(ms, 95)), "max": float(ms.max())}


# (label, N chunks after failure or None before any failure, bgr config overrides, value head overrides)
SETTINGS = [
    ("before failures", None, {}, {}),
    ("before failures, value_stride=2", None, {"value_stride": 2}, {}),
    ("before failures, value_stride=4", None, {"value_stride": 4}, {}),
    ("before failures, value 48x48", None, {}, {"resize_shape": (48, 48)}),
    ("before failures, value 48x48 + stride 4", None, {"value_stride": 4}, {"resize_shape": (48, 48)}),
    ("after failure, N=1", 1, {}, {}),
    ("after failure, N=3", 3, {}, {}),
    ("after failure, N=10", 10, {}, {}),
    ("after failure, N=10, rows repeated", 10, {"encode_once": False}, {}),
    ("after failure, N=10, value_stride=4", 10, {"value_stride": 4}, {}),
]
STATE_SKIPS = ("48x48", "rows repeated")  # no camera: nothing to resize or encode


def build(tmp: Path, obs: str, scheduler: str, value_overrides: dict):
    """Demos, and base / value checkpoints for one obs type and sampler (cached per value variant)."""
    pixels = obs == "pixels"
    root = tmp / f"demos_{obs}"
    if not root.exists():
        record_demos(
            lambda: PointGoalsEnv(obs_type="pixels_state" if pixels else "state", image_size=84),
            PointGoalsExpert, root, "local/point", range(4), use_videos=False,
        )  # fmt: skip
    base = tmp / f"base_{obs}_{scheduler}"
    if not base.exists():
        dcfg = tiny_diffusion_config()
        dcfg.down_dims = (64, 128, 256)
        dcfg.noise_scheduler_type = scheduler
        dcfg.num_inference_steps = 10 if scheduler == "DDIM" else None
        torch.manual_seed(0)
        make_checkpoint(dcfg, root, base, "local/point")
    tag = "_".join(f"{k}{v}" for k, v in value_overrides.items()) or "plain"
    value = tmp / f"value_{obs}_{tag}"
    if not value.exists():
        vcfg = state_value_config()
        vcfg.value_inputs = "images" if pixels else "state"
        for k, v in value_overrides.items():
            setattr(vcfg, k, v)
        torch.manual_seed(0)
        make_checkpoint(vcfg, root, value, "local/point")
    return base, value


def run(args) -> list[dict]:
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for obs in args.obs:
            obs_type = "pixels_state" if obs == "pixels" else "state"
            for scheduler in args.schedulers:
                steps = args.steps if scheduler == "DDIM" else max(8, args.steps // 2)
                base, _ = build(tmp, obs, scheduler, {})
                from lerobot.configs.policies import PreTrainedConfig
                from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
                from lerobot.policies.factory import make_pre_post_processors

                bcfg = PreTrainedConfig.from_pretrained(base)
                bare = DiffusionPolicy.from_pretrained(base, config=bcfg)
                bare_pre, bare_post = make_pre_post_processors(bcfg, pretrained_path=str(base))
                for num_envs in args.envs:
                    batch = observations(num_envs, obs == "pixels", rng)

                    def bare_step(batch=batch, bare=bare, bare_pre=bare_pre, bare_post=bare_post):
                        with torch.inference_mode():
                            bare_post(bare.select_action(bare_pre(dict(batch))))

                    bare.reset()
                    t_bare = summary(time_steps(bare_step, steps, args.repeats))
                    common = {"obs": obs, "sampler": f"{scheduler}-{10 if scheduler == 'DDIM' else 100}",
                              "envs": num_envs, "threads": args.threads}  # fmt: skip
                    rows.append(common | {"setting": "bare diffusion", "ms": t_bare, "x_bare": 1.0, "split": {}})
                    print(line(rows[-1]), flush=True)
                    for label, n, overrides, value_overrides in SETTINGS:
                        if obs == "state" and any(s in label for s in STATE_SKIPS):
                            continue
                        if scheduler == "DDPM" and ("stride=2" in label or "48x48 +" in label or "N=3" in label):
                            continue  # DDPM-100: the main rows only (each step of it is slow here)
                        _, value = build(tmp, obs, scheduler, value_overrides)
                        policy, pre, post = make_bgr_policy(
                            "bgr_point", "test", base, value, "bgr", {"num_samples": n or 1, **overrides},
                            obs_type=obs_type, image_size=84,
                        )  # fmt: skip
                        policy.eval()

                        def step(policy=policy, pre=pre, post=post, batch=batch):
                            with torch.inference_mode():
                                post(policy.select_action(pre(dict(batch))))

                        step()  # builds the per-env state
                        timers = Timers()
                        timers.wrap(policy, "_value_distribution", "value")
                        timers.wrap(policy, "sample_chunks", "sample")
                        timers.wrap(policy.controller, "observe", "monitor")
                        timers.wrap(policy.controller, "choose", "skew")
                        policy.controller.trigger.progress_ratio = 1e-9  # do the monitor's work, never trigger
                        if n is not None:
                            with torch.inference_mode():  # the rollout state was made under inference mode
                                policy.controller.memory.add(torch.arange(num_envs), torch.full((num_envs, 2), 0.4))
                        ms = time_steps(step, steps, args.repeats)
                        timed = len(ms) + 8
                        split = {k: v / timed * 1e3 for k, v in timers.total.items()}
                        row = common | {"setting": label, "ms": summary(ms), "split": split}
                        row["x_bare"] = row["ms"]["mean"] / t_bare["mean"]
                        rows.append(row)
                        print(line(row), flush=True)
    return rows


def line(row: dict) -> str:
    ms, sp = row["ms"], row["split"]
    keys = ("value", "monitor", "sample", "skew")
    split = " | ".join(f"{sp.get(k, 0):.2f}" for k in keys) if sp else " | ".join("–" for _ in keys)
    return (
        f"| {row['obs']} | {row['sampler']} | {row['envs']} | {row['setting']} | {ms['mean']:.2f} | {ms['p95']:.2f} | "
        f"{ms['max']:.1f} | {row['x_bare']:.2f}× | {split} |"
    )


HEADER = (
    "| obs | sampler | envs | setting | mean ms | p95 ms | max ms | × bare | value | monitor | sampling | skew |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=32, help="timed control steps per repeat (a multiple of 8)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--obs", nargs="+", choices=["state", "pixels"], default=["state", "pixels"])
    ap.add_argument("--schedulers", nargs="+", choices=["DDIM", "DDPM"], default=["DDIM", "DDPM"])
    ap.add_argument("--envs", nargs="+", type=int, default=[1, 8])
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the standing measurement: 1)")
    ap.add_argument("--out", type=Path, default=None, help="folder for overhead.json and overhead.md")
    args = ap.parse_args()
    print(f"torch {torch.__version__}, {args.threads} thread(s), {args.steps} x {args.repeats} steps per setting "
          f"(DDPM: half), 8 actions per chunk; per-step budget of 20 Hz control: {BUDGET_MS:.0f} ms")  # fmt: skip
    print(HEADER)
    t0 = time.time()
    rows = run(args)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        machine = {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                   "cpus": os.cpu_count(), "torch": torch.__version__, "threads": args.threads}  # fmt: skip
        cmd = "OMP_NUM_THREADS=1 python benchmarks/select_action_overhead.py " + " ".join(sys.argv[1:])
        (args.out / "overhead.json").write_text(
            json.dumps({"command": cmd, "machine": machine, "seconds": time.time() - t0, "rows": rows}, indent=1)
        )
        (args.out / "overhead.md").write_text(f"`{cmd}`\n\n{HEADER}\n" + "\n".join(line(r) for r in rows) + "\n")


if __name__ == "__main__":
    main()
