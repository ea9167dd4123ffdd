"""Does a DataLoader worker speed up ``lerobot-train`` on this machine? The same short base training with
``--num_workers`` 0, 1, 2, ..., timed, each against the first of the same run.

On CPU, LeRobotDataset's delta-timestamp queries cost about as much as a diffusion update; a worker overlaps them
with the update, but on 2 cores it also competes with it. The benchmark's default (one worker where there is a
spare core) is what this checks::

    OMP_NUM_THREADS=1 python benchmarks/train_workers.py --data <quick demos of bgr_objectlift> --env bgr_objectlift \\
        --steps 200 --workers 0 1 2 --out <scratch dir>

Per setting: the wall time of the whole ``lerobot-train`` run (start-up and save included) and, from its log's
last interval, the seconds per step (``updt_s`` + ``data_s``, the update and the wait for data).
"""

from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path

from lerobot_bgr_tools.benchmark_presets import PRESETS
from lerobot_bgr_tools.benchmark_training import train_policy

_TIMES = re.compile(r"updt_s:([0-9.]+) data_s:([0-9.]+)")


def last_interval(log: Path) -> tuple[float, float]:
    """(updt_s, data_s) of the last periodic line lerobot-train wrote to ``log``."""
    found = _TIMES.findall(log.read_text())
    if not found:
        raise ValueError(f"{log} has no 'updt_s:... data_s:...' line: did lerobot-train log any step?")
    updt, data = found[-1]
    return float(updt), float(data)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True, help="a demo dataset root (LeRobotDataset)")
    p.add_argument("--preset", default="quick", choices=sorted(PRESETS), help="whose base args and batch size")
    p.add_argument("--env", required=True, help="the task the demos are of (for the preset's base args)")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2], help="settings; the first is the baseline")
    p.add_argument("--out", type=Path, required=True, help="scratch directory (one training run per setting)")
    args = p.parse_args()
    if args.steps < 10:
        raise SystemExit("--steps must be >= 10 (the log's intervals are steps // 5)")
    preset = PRESETS[args.preset]
    rows = []
    for w in args.workers:
        out = args.out / f"workers{w}"
        if out.exists():
            raise SystemExit(f"{out} exists: give a fresh --out (a reused checkpoint would not be timed)")
        t0 = time.time()
        train_policy("diffusion", args.data, out, args.steps, 0, preset.base_args, preset.train_batch_size, w)
        wall = time.time() - t0
        updt, data = last_interval(out.with_name(out.name + ".log"))
        rows.append({"num_workers": w, "wall_s": round(wall, 1), "updt_s": updt, "data_s": data})
    base = rows[0]
    print(f"| num_workers | wall s ({args.steps} steps) | s/step (updt + data) | steps/s vs {base['num_workers']} |")
    print("|---|---|---|---|")
    for r in rows:
        step = r["updt_s"] + r["data_s"]
        r["speedup"] = round((base["updt_s"] + base["data_s"]) / step, 2)
        print(f"| {r['num_workers']} | {r['wall_s']} | {step:.3f} ({r['updt_s']:.3f} + {r['data_s']:.3f}) | "
              f"{r['speedup']:.2f}× |")  # fmt: skip
    (args.out / "train_workers.json").write_text(json.dumps({"steps": args.steps, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
