"""Per-step cost of the ``bgr`` policy against the bare diffusion policy, all settings in one run.

    OMP_NUM_THREADS=1 python benchmarks/select_action_overhead.py [--steps 32] [--out benchmarks/results/overhead]

Sub-policies have random weights (timing does not depend on training) and are built on a few demos:
``state`` is a state-only diffusion (UNet 64-128-256) on PointGoals with an MLP value head; ``pixels`` adds one
84x84 camera, one ResNet-18 (GroupNorm) in both the diffusion and the value head; ``pixels2`` is CaddyGrasp's
two 84x84 cameras (agentview and eye-in-hand, 4 scripted demos) with proprio, a ResNet-18 shared by the cameras in
each. ``--bases multi_task_dit`` times LeRobot's ``multi_task_dit`` (its default transformer, DDIM-10) over a
randomly initialised full-size CLIP ViT-B/16 (images resized to 224x224; no download: the compute is the same)
instead of the diffusion base, with the same bgr value head. Horizon 16, 8 executed actions per chunk, the
base's sampler DDIM-10 and DDPM-100. For 1 and 8 envs it times ``select_action`` of the bare diffusion, then of
bgr before any failure (value head + monitor, one chunk) and after failures (every env holds an avoidance point,
so each chunk boundary samples N chunks per env; N = 1, 3, 10), for the cost options of
``docs/decisions.md`` ("Cost per step"): ``value_stride`` (score every s-th step; staggered across envs, or
``value_stride_phase=aligned``: all envs in one batched pass), a value head on 48x48 images
(``--policy.value.resize_shape``), candidates denoised in half the base's steps
(``candidate_num_inference_steps``) and ``encode_once=false`` (repeated rows, for comparison).

Per setting: mean, p95 and max ms per control step over all timed steps (chunk boundaries included: the spike
the mean hides), the ratio of the means to the bare policy of the same obs / sampler / env count, and bgr's time
split into value head, monitor, sampling and skew. The bare policy is timed *between* each setting's steps, in
alternating blocks of one chunk (8 steps), and each ratio is against those paired bare steps, so a busy moment of
the machine slows both sides of a ratio alike; the "bare <base>" row pools every paired bare block. bgr runs
with ``k = 20`` (the robosuite tasks'), so strides 2, 4, 5 and 10 all divide it. Writes ``overhead.json`` (every
number, with the machine) and ``overhead.md`` (the table) to ``--out``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import shlex
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

from lerobot_bgr_envs.point import PointGoalsEnv, PointGoalsExpert
from lerobot_bgr_envs.recording import record_demos
from lerobot_bgr_tools.factory import make_bgr_policy
from lerobot_bgr_tools.small_models import NORM, make_checkpoint, state_value_config, tiny_diffusion_config

BUDGET_MS = 50.0  # one step of 20 Hz control


# obs setting -> (env type whose features and geometry bgr uses, its obs_type)
OBS = {
    "state": ("bgr_point", "state"),
    "pixels": ("bgr_point", "pixels_state"),
    "pixels2": ("bgr_caddy", "pixels_state"),
}
TASK = "pick up the object"  # the task string a multi_task_dit base is conditioned on


def observations(n: int, obs: str, features: dict, rng) -> dict:
    """A batch of ``n`` observations with the given input features (PointGoals: its goals as the env state)."""
    batch = {}
    for key, ft in features.items():
        if key.startswith("observation.images."):
            batch[key] = torch.rand(n, *ft.shape)
        else:
            batch[key] = torch.from_numpy(rng.uniform(-0.5, 0.5, (n, *ft.shape)).astype(np.float32))
    if OBS[obs][0] == "bgr_point":
        goals = PointGoalsEnv(obs_type=OBS[obs][1], image_size=84).goals.flatten()
        batch["observation.environment_state"] = torch.from_numpy(np.repeat(goals[None], n, 0).astype(np.float32))
    batch["task"] = [TASK] * n
    return batch


def offline_vit_b16(tmp: Path) -> str:
    """A random full-size CLIP ViT-B/16 filed in a private hub cache, offline, as a repo id ``multi_task_dit``
    loads (its encoder names must contain "clip")."""
    import huggingface_hub.constants as constants

    from lerobot_bgr_tools.offline_clip import install_in_hub_cache, save_clip

    repo = "bgr-bench/clip-vit-b-16"
    cache = tmp / "hub"
    if not cache.exists():
        install_in_hub_cache(save_clip(tmp / "clip", size="vit-b-16"), repo, cache)
    constants.HF_HUB_CACHE, constants.HF_HUB_OFFLINE = str(cache), True
    return repo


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


def time_paired(bare_step, step, steps: int, repeats: int, block: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Milliseconds of each of ``repeats x steps`` control steps of ``bare_step`` and of ``step``, timed in
    alternating blocks of ``block`` steps (one chunk each), after a warm-up chunk of each: whatever else the
    machine does meanwhile falls on both alike, so their ratio is steadier than two separate timings."""
    for _ in range(block):
        bare_step()
        step()
    bare, bgr = [], []
    for _ in range(-(-repeats * steps // block)):
        for fn, out in ((bare_step, bare), (step, bgr)):
            for _ in range(block):
                t0 = time.perf_counter()
                fn()
                out.append((time.perf_counter() - t0) * 1e3)
    return np.asarray(bare), np.asarray(bgr)


def summary(ms: np.ndarray) -> dict:
    return {"mean": float(ms.mean()), "p95": float(np.percentile(ms, 95)), "max": float(ms.max())}


K = 20  # the robosuite tasks' k: every stride below divides it
ALIGNED = {"value_stride_phase": "aligned"}
HALF = "half"  # candidate_num_inference_steps: half the base's own steps (DDIM-5 / DDPM-50)
# (label, N chunks after failure or None before any failure, bgr config overrides, value head overrides)
SETTINGS = [
    ("before failures", None, {}, {}),
    ("before failures, value_stride=2", None, {"value_stride": 2}, {}),
    ("before failures, value_stride=4", None, {"value_stride": 4}, {}),
    ("before failures, value_stride=4 aligned", None, {"value_stride": 4, **ALIGNED}, {}),
    ("before failures, value_stride=5 aligned", None, {"value_stride": 5, **ALIGNED}, {}),
    ("before failures, value_stride=10 aligned", None, {"value_stride": 10, **ALIGNED}, {}),
    ("before failures, value 48x48", None, {}, {"resize_shape": (48, 48)}),
    ("before failures, value 48x48 + stride 4 aligned", None, {"value_stride": 4, **ALIGNED},
     {"resize_shape": (48, 48)}),
    ("after failure, N=1", 1, {}, {}),
    ("after failure, N=3", 3, {}, {}),
    ("after failure, N=10", 10, {}, {}),
    ("after failure, N=10, rows repeated", 10, {"encode_once": False}, {}),
    ("after failure, N=10, value_stride=4", 10, {"value_stride": 4}, {}),
    ("after failure, N=10, candidates at half steps", 10, {"candidate_num_inference_steps": HALF}, {}),
    ("after failure, N=10, half steps + stride 5 aligned", 10,
     {"candidate_num_inference_steps": HALF, "value_stride": 5, **ALIGNED}, {}),
    ("after failure, N=10, half steps + stride 10 aligned", 10,
     {"candidate_num_inference_steps": HALF, "value_stride": 10, **ALIGNED}, {}),
]  # fmt: skip
STATE_SKIPS = ("48x48", "rows repeated")  # no camera: nothing to resize or encode
DDPM_ROWS = ("before failures", "value_stride=10 aligned", "N=1", "N=10", "candidates at half steps")  # DDPM: slow


def demos(tmp: Path, obs: str) -> tuple[Path, str]:
    """A few demos with ``obs``'s features (the checkpoints' normalisation stats): root and repo id."""
    env_type, obs_type = OBS[obs]
    root, repo = tmp / f"demos_{obs}", f"local/{obs}"
    if root.exists():
        return root, repo
    if env_type == "bgr_point":
        record_demos(lambda: PointGoalsEnv(obs_type=obs_type, image_size=84), PointGoalsExpert, root, repo, range(4),
                     use_videos=False)  # fmt: skip
    else:
        from lerobot_bgr_tools.collect import CollectRequest, collect

        collect(CollectRequest(env=env_type, episodes=4, root=root, repo_id=repo, obs_type=obs_type, videos=False))
    return root, repo


def base_config(base_type: str, scheduler: str, tmp: Path):
    if base_type == "multi_task_dit":
        from lerobot.policies.multi_task_dit.configuration_multi_task_dit import MultiTaskDiTConfig

        clip = offline_vit_b16(tmp)
        return MultiTaskDiTConfig(
            device="cpu", horizon=16, n_action_steps=8, n_obs_steps=2, objective="diffusion",
            noise_scheduler_type=scheduler, num_inference_steps=10 if scheduler == "DDIM" else None,
            vision_encoder_name=clip, text_encoder_name=clip, image_resize_shape=(224, 224), image_crop_shape=None,
            normalization_mapping=NORM,
        )  # fmt: skip
    dcfg = tiny_diffusion_config()
    dcfg.down_dims = (64, 128, 256)
    dcfg.noise_scheduler_type = scheduler
    dcfg.num_inference_steps = 10 if scheduler == "DDIM" else None
    return dcfg


def build(tmp: Path, obs: str, scheduler: str, value_overrides: dict, base_type: str = "diffusion"):
    """Demos, and base / value checkpoints for one obs type, base type and sampler (cached per value variant)."""
    root, repo = demos(tmp, obs)
    base = tmp / f"base_{obs}_{base_type}_{scheduler}"
    if not base.exists():
        torch.manual_seed(0)
        make_checkpoint(base_config(base_type, scheduler, tmp), root, base, repo)
    tag = "_".join(f"{k}{v}" for k, v in value_overrides.items()) or "plain"
    value = tmp / f"value_{obs}_{tag}"
    if not value.exists():
        vcfg = state_value_config()
        vcfg.value_inputs = "state" if obs == "state" else "images"
        for k, v in value_overrides.items():
            setattr(vcfg, k, v)
        torch.manual_seed(0)
        make_checkpoint(vcfg, root, value, repo)
    return base, value


def run(args) -> list[dict]:
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    from lerobot_bgr_tools.factory import policy_config

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for base_type in args.bases:
            for obs in args.obs:
                env_type, obs_type = OBS[obs]
                for scheduler in args.schedulers:
                    steps = args.steps if scheduler == "DDIM" else max(8, args.steps // 2)
                    base, _ = build(tmp, obs, scheduler, {}, base_type)
                    bcfg = policy_config(base)
                    with contextlib.redirect_stdout(io.StringIO()):  # transformers' load report
                        bare = get_policy_class(bcfg.type).from_pretrained(base, config=bcfg)
                    bare_pre, bare_post = make_pre_post_processors(bcfg, pretrained_path=str(base))
                    for num_envs in args.envs:
                        rows += time_settings(args, tmp, base_type, obs, env_type, obs_type, scheduler, steps, base,
                                              bare, bare_pre, bare_post, num_envs, rng)  # fmt: skip
    return rows


def time_settings(args, tmp, base_type, obs, env_type, obs_type, scheduler, steps, base, bare, bare_pre, bare_post,
                  num_envs, rng) -> list[dict]:  # fmt: skip
    """Every setting's row for one base, obs type, sampler and env count, each paired with the bare base."""
    rows = []
    batch = observations(num_envs, obs, bare.config.input_features, rng)

    def bare_step(batch=batch, bare=bare, bare_pre=bare_pre, bare_post=bare_post):
        with torch.inference_mode():
            bare_post(bare.select_action(bare_pre(dict(batch))))

    bare.reset()
    own_steps = 10 if scheduler == "DDIM" else 100
    common = {"base": base_type, "obs": obs, "sampler": f"{scheduler}-{own_steps}", "envs": num_envs,
              "threads": args.threads}  # fmt: skip
    bare_row = common | {"setting": f"bare {base_type}", "x_bare": 1.0, "split": {}}
    rows.append(bare_row)
    all_bare = []
    for label, n, overrides, value_overrides in SETTINGS:
        if obs == "state" and any(s in label for s in STATE_SKIPS):
            continue
        if scheduler == "DDPM" and not any(label.endswith(r) for r in DDPM_ROWS):
            continue  # DDPM-100: the main rows only (each step of it is slow here)
        if args.settings and label not in args.settings:
            continue
        if overrides.get("candidate_num_inference_steps") == HALF:
            overrides = overrides | {"candidate_num_inference_steps": own_steps // 2}
        _, value = build(tmp, obs, scheduler, value_overrides, base_type)
        with contextlib.redirect_stdout(io.StringIO()):
            policy, pre, post = make_bgr_policy(
                env_type, "test", base, value, "bgr", {"k": K, "num_samples": n or 1, **overrides},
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
            dims = policy.action_space.position_dim
            with torch.inference_mode():  # the rollout state was made under inference mode
                policy.controller.memory.add(torch.arange(num_envs), torch.full((num_envs, dims), 0.4))
        ms_bare, ms = time_paired(bare_step, step, steps, args.repeats)
        all_bare.append(ms_bare)
        timed = len(ms) + 8
        split = {k: v / timed * 1e3 for k, v in timers.total.items()}
        row = common | {"setting": label, "ms": summary(ms), "split": split}
        row["bare_ms"] = summary(ms_bare)  # the bare policy's steps timed between this one's
        row["x_bare"] = row["ms"]["mean"] / row["bare_ms"]["mean"]
        rows.append(row)
        print(line(row), flush=True)
    bare_row["ms"] = summary(np.concatenate(all_bare))  # every paired bare block pooled
    print(line(bare_row), flush=True)
    return rows


def line(row: dict) -> str:
    ms, sp = row["ms"], row["split"]
    keys = ("value", "monitor", "sample", "skew")
    split = " | ".join(f"{sp.get(k, 0):.2f}" for k in keys) if sp else " | ".join("–" for _ in keys)
    return (
        f"| {row.get('base', 'diffusion')} | {row['obs']} | {row['sampler']} | {row['envs']} | {row['setting']} | "
        f"{ms['mean']:.2f} | {ms['p95']:.2f} | "
        f"{ms['max']:.1f} | {row['x_bare']:.2f}× | {split} |"
    )


HEADER = (
    "| base | obs | sampler | envs | setting | mean ms | p95 ms | max ms | × bare | value | monitor | sampling "
    "| skew |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def median_of(runs: list[Path]) -> str:
    """The median × bare of each setting over several runs' ``overhead.json`` (each ratio paired within its run),
    with every run's own ratio beside it."""

    def key_of(row: dict) -> tuple:
        return row.get("base", "diffusion"), row["obs"], row["sampler"], row["envs"], row["setting"]

    tables = [json.loads((r / "overhead.json").read_text())["rows"] for r in runs]
    keys = [key_of(r) for r in tables[0]]
    lines = ["| base | obs | sampler | envs | setting | median × bare | runs |", "|---|---|---|---|---|---|---|"]
    for key in keys:
        ratios = [row["x_bare"] for rows in tables for row in rows if key_of(row) == key]
        if len(ratios) != len(tables):
            raise SystemExit(f"{key} is not in every run: they are not runs of one setting list")
        runs_text = ", ".join(f"{x:.2f}×" for x in ratios)
        lines.append("| " + " | ".join(str(k) for k in key) + f" | {float(np.median(ratios)):.2f}× | {runs_text} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=32, help="timed control steps per repeat (a multiple of 8)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--obs", nargs="+", choices=sorted(OBS), default=["state", "pixels"])
    ap.add_argument("--bases", nargs="+", choices=["diffusion", "multi_task_dit"], default=["diffusion"])
    ap.add_argument(
        "--settings", nargs="+", default=None, help="only these settings (their labels as the table prints them)"
    )
    ap.add_argument("--schedulers", nargs="+", choices=["DDIM", "DDPM"], default=["DDIM", "DDPM"])
    ap.add_argument("--envs", nargs="+", type=int, default=[1, 8])
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the standing measurement: 1)")
    ap.add_argument("--out", type=Path, default=None, help="folder for overhead.json and overhead.md")
    ap.add_argument("--median-of", nargs="+", type=Path, default=None,
                    help="no timing: the median ratio of each setting over these runs' --out folders")  # fmt: skip
    args = ap.parse_args()
    if args.median_of:
        print(median_of(args.median_of))
        return
    print(f"torch {torch.__version__}, {args.threads} thread(s), {args.steps} x {args.repeats} steps per setting "
          f"(DDPM: half), 8 actions per chunk; per-step budget of 20 Hz control: {BUDGET_MS:.0f} ms")  # fmt: skip
    print(HEADER)
    t0 = time.time()
    rows = run(args)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        machine = {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                   "cpus": os.cpu_count(), "torch": torch.__version__, "threads": args.threads}  # fmt: skip
        cmd = "OMP_NUM_THREADS=1 python benchmarks/select_action_overhead.py " + shlex.join(sys.argv[1:])
        (args.out / "overhead.json").write_text(
            json.dumps({"command": cmd, "machine": machine, "seconds": time.time() - t0, "rows": rows}, indent=1)
        )
        (args.out / "overhead.md").write_text(f"`{cmd}`\n\n{HEADER}\n" + "\n".join(line(r) for r in rows) + "\n")


if __name__ == "__main__":
    main()
