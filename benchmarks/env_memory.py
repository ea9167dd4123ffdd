"""Memory of a batch of Franka envs in one process, against robosuite's defaults in the same run.

robosuite sizes MuJoCo's arena from ``njmax = nconmax = 5000`` (1.3 GB) and makes an offscreen GL context per env
at start-up; on a CPU machine (software EGL) that context holds about 0.45 GB. Our envs size the arena at 64 MB
and make the context on the first ``render()`` (state-only envs). Each setting runs in a fresh process; the resident
set size is read after making the envs, after one reset each, and after one frame from the first::

    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/env_memory.py --env bgr_objectlift --variant adversarial --n 8
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys


def rss_mb() -> int:
    with open(f"/proc/{os.getpid()}/status") as f:
        return int(f.read().split("VmRSS:")[1].split()[0]) // 1024


def measure(env_type: str, variant: str, n: int, robosuite_defaults: bool) -> dict:
    """In this process: resident MB at start, after ``n`` envs, after a reset each, after one frame."""
    from lerobot_bgr_envs import robosuite_task
    from lerobot_bgr_tools.factory import make_env_fn

    if robosuite_defaults:
        robosuite_task.ARENA_MEMORY = None
    make = make_env_fn(env_type, variant, obs_type="state")
    row = {"start": rss_mb()}
    envs = [make() for _ in range(n)]
    if robosuite_defaults:  # a context per env at start-up, as robosuite makes them
        for e in envs:
            e.unwrapped._rs.ensure_renderer()
    row["made"] = rss_mb()
    for i, e in enumerate(envs):
        e.reset(seed=i)
    row["reset"] = rss_mb()
    envs[0].render()
    row["rendered"] = rss_mb()
    for e in envs:
        e.close()
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="bgr_objectlift")
    p.add_argument("--variant", default="adversarial")
    p.add_argument("--n", type=int, default=8, help="envs in the batch")
    p.add_argument("--child", choices=["ours", "robosuite"], default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(measure(args.env, args.variant, args.n, args.child == "robosuite")))
        return
    rows = {}
    for mode in ("robosuite", "ours"):
        cmd = [sys.executable, __file__, "--env", args.env, "--variant", args.variant, "--n", str(args.n),
               "--child", mode]  # fmt: skip
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        rows[mode] = json.loads(out.strip().splitlines()[-1])
    base = rows["robosuite"]
    print(f"{args.env}/{args.variant}, {args.n} state-only envs in one process, resident MB")
    print("| setting | start | envs made | after a reset each | after one frame | growth (vs robosuite's) |")
    print("|---|---|---|---|---|---|")
    for mode, r in rows.items():
        growth = r["rendered"] - r["start"]
        ratio = growth / max(base["rendered"] - base["start"], 1)
        print(f"| {mode} | {r['start']} | {r['made']} | {r['reset']} | {r['rendered']} | {growth} ({ratio:.2f}×) |")


if __name__ == "__main__":
    main()
