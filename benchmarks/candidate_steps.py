"""What denoising the N candidates in fewer steps (``--policy.candidate_num_inference_steps``) does to them.

    OMP_NUM_THREADS=1 python benchmarks/candidate_steps.py --env bgr_caddy --base <diffusion ckpt> \\
        --value <bgr_value ckpt> --dataset <the base's demo dataset root> --frames 64 --steps 5 3 \\
        --out benchmarks/results/candidate_steps/bgr_caddy.json

For observation histories taken from the demos (two consecutive frames, as the base sees them), the ``bgr``
policy draws N candidates with the base's own denoising steps and, from the *same* initial noise, with each of
``--steps``. Per step count it reports, in the action space's position dims (state units, metres for the Franka
tasks), over the chunk's executed points:

* shift: the mean distance between a candidate at fewer steps and the same-noise candidate at the base's;
* spread: the mean distance between two candidates at the base's steps (different noise) — what skew chooses
  among. A shift well below the spread leaves skew the same choices;
* choice agreement: with a failure remembered at the last point of one base-step candidate (a failure along one
  of the strategies on offer), the share of histories where Eq. (skew) picks the same candidate at fewer steps
  (near-ties may flip without harm), and the clearance skew reaches: the chosen candidate's smallest distance
  to the failure, averaged (what skew maximises);
* ms per sampling call (N rows).

The closed-loop effect (success on matched start states) is ``benchmarks/ablation.py``'s to measure.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_bgr import skew_select_batched
from lerobot_bgr_tools.benchmark_presets import TASKS
from lerobot_bgr_tools.factory import make_bgr_policy


def histories(dataset_root: Path, frames: int, seed: int) -> list[list[dict]]:
    """``frames`` pairs of consecutive demo observations (batch dicts of one env), at random frames t >= 1."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(f"local/{dataset_root.name}", root=dataset_root)
    ep = np.asarray(ds.hf_dataset["episode_index"])
    rng = np.random.default_rng(seed)
    picks = rng.choice(np.nonzero(np.r_[False, ep[1:] == ep[:-1]])[0], size=frames, replace=False)
    out = []
    for i in sorted(picks.tolist()):
        pair = []
        for j in (i - 1, i):
            item = ds[j]
            batch = {k: v.unsqueeze(0) for k, v in item.items() if k.startswith("observation.")}
            batch["task"] = [item["task"]]
            pair.append(batch)
        out.append(pair)
    return out


def mean_dist(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm(dim=-1).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", required=True, choices=sorted(TASKS))
    ap.add_argument("--base", type=Path, required=True)
    ap.add_argument("--value", type=Path, required=True)
    ap.add_argument("--dataset", type=Path, required=True, help="root of a LeRobotDataset of the task")
    ap.add_argument("--frames", type=int, default=64)
    ap.add_argument("--num-samples", type=int, default=10)
    ap.add_argument("--steps", type=int, nargs="+", default=[5, 3])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    policy, pre, _ = make_bgr_policy(args.env, "train", args.base, args.value, "bgr")
    policy.eval()
    own = policy.base.config.num_inference_steps
    n, horizon, adim = args.num_samples, policy.base.config.horizon, policy.base.config.action_feature.shape[0]
    gen = torch.Generator().manual_seed(args.seed)
    stats = {s: {"shift": [], "agree": [], "clear": [], "ms": []} for s in [own, *args.steps]}
    spread = []
    for pair in histories(args.dataset, args.frames, args.seed):
        policy.reset()
        with torch.inference_mode():
            for batch in pair:  # the history the base conditions on
                policy.select_action(pre(batch))
            loop = policy.step_loop
            observed = loop.space.observed_position(pair[-1]["observation.state"].float())
            noise = torch.randn(n, horizon, adim, generator=gen)
            points = {}
            for s in stats:
                policy.config.candidate_num_inference_steps = s
                t0 = time.perf_counter()
                chunks = policy.sample_chunks(torch.tensor([0]), torch.tensor([n]), noise=noise).float()
                stats[s]["ms"].append((time.perf_counter() - t0) * 1e3)
                points[s] = loop.space.chunk_points(chunks, observed.expand(n, -1)) / loop.skew_scale
        ref = points[own]
        i, j = torch.triu_indices(n, n, 1)
        spread.append(mean_dist(ref[i], ref[j]))
        avoid = ref[int(torch.randint(n, (1,), generator=gen))][-1].view(1, 1, -1)
        choice = skew_select_batched(ref[None], avoid)[0]
        for s in stats:
            stats[s]["shift"].append(mean_dist(points[s], ref))
            idx, clear = skew_select_batched(points[s][None], avoid)
            stats[s]["agree"].append(bool(idx == choice))
            stats[s]["clear"].append(float(clear.sqrt()))
    rows = [
        {
            "steps": s,
            "shift": float(np.mean(v["shift"])),
            "spread": float(np.mean(spread)),
            "choice_agreement": float(np.mean(v["agree"])),
            "clearance": float(np.mean(v["clear"])),
            "ms_per_call": float(np.median(v["ms"])),
        }
        for s, v in stats.items()
    ]
    print(f"{args.env}: N = {n}, {args.frames} demo histories; base's own steps: {own}; distances in skew units")
    print("| denoising steps | shift vs own steps | spread between candidates | same skew choice | clearance | "
          "ms per call |\n|---|---|---|---|---|---|")  # fmt: skip
    for r in rows:
        print(f"| {r['steps']} | {r['shift']:.4f} | {r['spread']:.4f} | {r['choice_agreement']:.2f} | "
              f"{r['clearance']:.4f} | {r['ms_per_call']:.0f} |")  # fmt: skip
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        cmd = "OMP_NUM_THREADS=1 python benchmarks/candidate_steps.py " + " ".join(sys.argv[1:])
        args.out.write_text(json.dumps({"command": cmd, "env": args.env, "num_samples": n, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
