"""``lerobot-bgr check``: check a checkpoint (folder or hub id) the way loading it would, without loading it.

A thin parser over :func:`lerobot_policy_bgr.checkpoint_safety.check_any_checkpoint`, which is what the bgr and
bgr_value policy types run before LeRobot reads a checkpoint's files.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="checkpoint folder or hub id (owner/name)")
    parser.add_argument("--revision", default=None, help="hub revision (branch, tag or commit)")


def run(args: argparse.Namespace) -> str:
    """Check ``args.path``; exit with the refusal's reason, or say which kind of checkpoint passed."""
    from lerobot_policy_bgr.checkpoint_safety import UnsafeCheckpointError, check_any_checkpoint

    try:
        kind = check_any_checkpoint(args.path, args.revision)
    except (UnsafeCheckpointError, FileNotFoundError) as e:
        raise SystemExit(f"refused: {e}") from None
    print(f"{args.path}: a {kind} checkpoint; config, weights and processors pass the loading checks")
    return kind
