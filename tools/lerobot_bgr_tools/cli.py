"""The ``lerobot-bgr`` console script: what LeRobot's own CLIs don't cover.

Training and evaluation go through ``lerobot-train`` / ``lerobot-eval`` with ``--policy.type=bgr_value``
or ``bgr``; this tool adds the demo, data collection, value-head reports and the benchmark.
"""

from __future__ import annotations

import argparse
import importlib
import sys

DESCRIPTION = (
    "Bellman-Guided Retrials for LeRobot: what LeRobot's own CLIs don't cover. Train and evaluate with "
    "lerobot-train / lerobot-eval --policy.type=bgr_value or bgr."
)

# subcommand -> (module with add_arguments/run, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("lerobot_bgr.demo", "Algorithm 1 on a synthetic point world: four methods on matched seeds, with plots"),
    "showcase": (
        "lerobot_bgr_tools.showcase",
        "The committed checkpoints on CaddyGrasp: base / bgr_no_skew / bgr on 8 matched start states, with a figure",
    ),
    "collect": (
        "lerobot_bgr_tools.collect",
        "Record scripted-expert demos into a LeRobotDataset v3 (parallel workers, resumable)",
    ),
    "teleop": (
        "lerobot_bgr_tools.teleop",
        "Record your own Franka demos with a robosuite keyboard / SpaceMouse into the same dataset format",
    ),
    "benchmark": (
        "lerobot_bgr_tools.benchmark",
        "Demos -> lerobot-train -> base / interval / bgr_no_skew / bgr on matched seeds -> results and figures",
    ),
    "calibrate": (
        "lerobot_bgr_tools.calibrate",
        "Pick bgr's progress_ratio from successful base-policy rollouts (the base's own pace, not the experts')",
    ),
    "select-adversarial": (
        "lerobot_bgr_tools.select_adversarial",
        "Pick SimObjectLift's adversarial objects: the novel ones a trained base policy lifts least often",
    ),
    "bundle": (
        "lerobot_bgr_tools.bundle",
        "Bundle a trained base (diffusion, multi_task_dit) and a bgr_value head into one bgr checkpoint",
    ),
    "check": (
        "lerobot_bgr_tools.check",
        "Check a checkpoint (folder or hub id) the way loading it would, and name any file that would be refused",
    ),
    "record-rollouts": (
        "lerobot_bgr_tools.rollouts",
        "Record the base policy's own rollouts, failures kept, as a LeRobotDataset (for a failure-aware value head)",
    ),
    "value-report": (
        "lerobot_bgr_tools.value_report",
        "Plot a trained bgr_value head against true progress and replay the monitor on held-out episodes",
    ),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """All subcommands are listed; only ``command``'s module is imported (LeRobot is slow to import)."""
    parser = argparse.ArgumentParser(prog="lerobot-bgr", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if name == command:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in SUBCOMMANDS else None)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    importlib.import_module(args._module).run(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
