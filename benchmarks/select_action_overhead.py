"""Per-step cost of the ``bgr`` policy against the bare diffusion policy, measured in the same run.

    OMP_NUM_THREADS=1 python benchmarks/select_action_overhead.py [--steps 48] [--obs state|pixels]

Sub-policies have random weights (timing does not depend on training) and are built on a few PointGoals
demos: ``--obs state`` uses a state-only diffusion (UNet 64-128-256) and an MLP value head; ``--obs pixels``
adds an 84x84 camera, one ResNet-18 (GroupNorm) per camera in both. DDIM with 10 steps (or
``--scheduler DDPM``: 100), horizon 16, 8 executed actions per chunk. For 1 and 8 envs it times
``select_action`` of the bare diffusion and of bgr before any failure (value head + monitor only, one chunk)
and after failures (N chunks per boundary, N in 1, 3, 10), and splits bgr's time into value head, monitor,
sampling and skew.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from point_policies import make_bgr, make_checkpoint, point_value_config, tiny_diffusion_config  # noqa: E402

from lerobot_bgr_envs.point import PointGoalsEnv, PointGoalsExpert  # noqa: E402
from lerobot_bgr_envs.recording import record_demos  # noqa: E402


def _obs(n: int, pixels: bool, rng) -> dict:
    env = PointGoalsEnv(obs_type="pixels_state" if pixels else "state", image_size=84)
    pos = rng.uniform(-0.5, 0.5, (n, 2)).astype(np.float32)
    batch = {
        "observation.state": torch.from_numpy(pos),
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


def time_steps(step_fn, steps: int, repeats: int = 3) -> float:
    """Mean ms per step over ``steps`` steps (whole chunks), the best of ``repeats`` runs (less noise)."""
    step_fn()  # warm-up (allocations, first chunk)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            step_fn()
        best = min(best, (time.perf_counter() - t0) / steps * 1e3)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=48, help="timed control steps per setting (a multiple of 8)")
    ap.add_argument("--obs", choices=["state", "pixels"], default="state")
    ap.add_argument(
        "--scheduler",
        choices=["DDIM", "DDPM"],
        default="DDIM",
        help="DDIM with 10 steps, or LeRobot's default DDPM with 100 (the paper's setting)",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    pixels = args.obs == "pixels"
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "demos"
        obs_type = "pixels_state" if pixels else "state"
        record_demos(
            lambda: PointGoalsEnv(obs_type=obs_type, image_size=84),
            PointGoalsExpert,
            root,
            "local/point",
            range(4),
            use_videos=False,
        )
        dcfg = tiny_diffusion_config()
        dcfg.down_dims = (64, 128, 256)
        dcfg.noise_scheduler_type = args.scheduler
        dcfg.num_inference_steps = 10 if args.scheduler == "DDIM" else None
        vcfg = point_value_config()
        vcfg.value_inputs = "images" if pixels else "state"
        base = make_checkpoint(dcfg, root, Path(tmp) / "base")
        value = make_checkpoint(vcfg, root, Path(tmp) / "value")
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
        from lerobot.policies.factory import make_pre_post_processors

        bcfg = PreTrainedConfig.from_pretrained(base)
        bare = DiffusionPolicy.from_pretrained(base, config=bcfg)
        bare_pre, bare_post = make_pre_post_processors(bcfg, pretrained_path=str(base))

        steps = "DDIM-10" if args.scheduler == "DDIM" else "DDPM-100"
        print(
            f"obs={args.obs}, torch {torch.__version__}, 1 thread, {args.steps} steps per setting, {steps}, "
            f"8 actions per chunk"
        )
        print(
            f"{'envs':>4} {'setting':>23} | {'ms/step':>8} {'x bare':>7} | {'value':>6} {'monitor':>7} "
            f"{'sample':>7} {'skew':>6} (ms/step)"
        )
        for num_envs in (1, 8):
            batch = _obs(num_envs, pixels, rng)

            def bare_step(batch=batch):
                with torch.inference_mode():
                    bare_post(bare.select_action(bare_pre(dict(batch))))

            bare.reset()
            t_bare = time_steps(bare_step, args.steps)
            print(f"{num_envs:>4} {'bare diffusion':>23} | {t_bare:8.2f} {1.0:7.2f} |")
            settings = [("bgr, before failures", 1, False)] + [(f"bgr, after fail, N={n}", n, True) for n in (1, 3, 10)]
            for label, n, failed in settings:
                policy, pre, post = make_bgr(
                    base, value, mode="bgr", num_samples=n, env_kwargs={"obs_type": obs_type, "image_size": 84}
                )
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
                if failed:
                    with torch.inference_mode():  # the rollout state was made under inference mode
                        policy.controller.memory.add(torch.arange(num_envs), torch.full((num_envs, 2), 0.4))
                t = time_steps(step, args.steps)
                per = {k: v / (3 * args.steps + 1) * 1e3 for k, v in timers.total.items()}  # mean over all runs
                print(
                    f"{num_envs:>4} {label:>23} | {t:8.2f} {t / t_bare:7.2f} | {per.get('value', 0):6.2f} "
                    f"{per.get('monitor', 0):7.2f} {per.get('sample', 0):7.2f} {per.get('skew', 0):6.2f}"
                )


if __name__ == "__main__":
    main()
