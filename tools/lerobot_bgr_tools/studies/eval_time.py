"""What ``lerobot-eval`` of a ``bgr`` checkpoint costs on one of our envs, by setting, in one run.

    python benchmarks/lerobot_eval_time.py --policy-path <bgr checkpoint> --env bgr_caddy --task test \\
        --episodes 8 --settings batch8 batch8_unfrozen

Each setting is one ``lerobot-eval`` subprocess on the same start states (``--seed``): ``batch<B>`` runs B envs in
one SyncVectorEnv with the plugin's env default (a finished sub-env frozen, LeRobot's ``FreezeAfterEpisodeEnd``),
``batch<B>_unfrozen`` the same with ``--env.freeze_finished=false`` (LeRobot's own default vector env: finished
sub-envs go on simulating until the batch's last episode ends), ``batch1`` LeRobot's automatic batch size on a
2-core machine. Reported per setting: the wall time of the whole command (imports and model loading included),
lerobot-eval's own ``eval_s``, seconds per episode, success, and each wall time as a ratio to the first setting's.
Settings run one after another, so run nothing else beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

SETTING = re.compile(r"^batch(\d+)(_unfrozen)?$")


def setting_flags(setting: str, episodes: int) -> list[str]:
    """The lerobot-eval flags of one setting name (``batch8``, ``batch8_unfrozen``, ``batch1``)."""
    m = SETTING.match(setting)
    if m is None:
        raise ValueError(f"setting {setting!r}: expected batch<B> or batch<B>_unfrozen (e.g. batch8)")
    batch = int(m.group(1))
    if not 1 <= batch <= episodes:
        raise ValueError(f"setting {setting!r}: batch size {batch} must be between 1 and --episodes {episodes}")
    flags = [f"--eval.batch_size={batch}", "--eval.use_async_envs=false"]
    return flags + (["--env.freeze_finished=false"] if m.group(2) else [])


def eval_command(policy_path: str, env: str, task: str, episodes: int, seed: int, out: Path, setting: str,
                 extra: list[str]) -> list[str]:  # fmt: skip
    """The ``lerobot-eval`` command line of one setting (what a user would type, plus an output folder)."""
    return [
        "lerobot-eval", f"--policy.path={policy_path}", f"--env.type={env}", f"--env.task={task}",
        f"--eval.n_episodes={episodes}", f"--seed={seed}", "--policy.device=cpu", f"--output_dir={out}",
        *setting_flags(setting, episodes), *extra,
    ]  # fmt: skip


def run_setting(cmd: list[str], log: Path) -> dict:
    """Run one lerobot-eval; its wall time and what its ``eval_info.json`` says."""
    out = Path(next(a for a in cmd if a.startswith("--output_dir=")).split("=", 1)[1])
    t0 = time.time()
    with log.open("w") as f:
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
    wall = time.time() - t0
    if proc.returncode != 0:
        raise SystemExit(f"lerobot-eval failed (exit {proc.returncode}); its output: {log}")
    overall = json.loads((out / "eval_info.json").read_text())["overall"]
    return {"wall_s": wall, "eval_s": overall["eval_s"], "eval_ep_s": overall["eval_ep_s"],
            "pc_success": overall["pc_success"], "n_episodes": overall["n_episodes"]}  # fmt: skip


def table(rows: list[dict]) -> str:
    first = rows[0]["wall_s"]
    lines = ["| setting | wall (s) | eval_s | s / episode | success | wall vs first |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['setting']} | {r['wall_s']:.0f} | {r['eval_s']:.0f} | {r['eval_ep_s']:.1f} | "
                     f"{r['pc_success']:.0f} % of {r['n_episodes']} | {r['wall_s'] / first:.2f}× |")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy-path", required=True, help="a bgr checkpoint (lerobot-bgr bundle's output)")
    ap.add_argument("--env", default="bgr_caddy")
    ap.add_argument("--task", default="test")
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1000, help="lerobot-eval's --seed (env seeds are seed + episode)")
    ap.add_argument("--settings", nargs="+", default=["batch8", "batch8_unfrozen"])
    ap.add_argument("--extra", default="", help="more lerobot-eval flags for every setting, one shell string")
    ap.add_argument("--out", type=Path, required=True, help="folder for each setting's eval output and eval_time.json")
    args = ap.parse_args()
    for s in args.settings:
        setting_flags(s, args.episodes)  # refuse a bad name before anything runs
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for s in args.settings:
        cmd = eval_command(args.policy_path, args.env, args.task, args.episodes, args.seed, args.out / s, s,
                           shlex.split(args.extra))  # fmt: skip
        print(f"[{time.strftime('%H:%M:%S')}] {s}: {shlex.join(cmd)}", flush=True)
        rows.append({"setting": s, "command": shlex.join(cmd), **run_setting(cmd, args.out / f"{s}.log")})
        print(table(rows), flush=True)
    machine = {"platform": platform.platform(), "cpus": os.cpu_count(), "python": sys.version.split()[0]}
    record = {"command": "python benchmarks/lerobot_eval_time.py " + shlex.join(sys.argv[1:]), "machine": machine,
              "rows": rows}  # fmt: skip
    (args.out / "eval_time.json").write_text(json.dumps(record, indent=1))
    (args.out / "eval_time.md").write_text(f"`{record['command']}`\n\n{table(rows)}\n")
