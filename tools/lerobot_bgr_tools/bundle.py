"""``lerobot-bgr bundle``: two trained checkpoints (a base bgr can wrap: diffusion or multi_task_dit; and a
bgr_value head) -> one bgr checkpoint.

The bundle holds both sub-policies with their processors, the action space and any other bgr setting (e.g. the
``progress_ratio`` that ``lerobot-bgr calibrate`` printed), so that ``lerobot-eval --policy.path=<bundle>``,
``push_to_hub`` and ``BGRPolicy.from_pretrained`` need nothing else. It is built — and so checked, like any
bgr policy — on the sub-policies' own features before it is written.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--base", required=True, help="base checkpoint: diffusion or multi_task_dit (a pretrained_model dir or hub id)"
    )
    parser.add_argument("--value", required=True, help="bgr_value checkpoint (a pretrained_model dir or hub id)")
    parser.add_argument("--out", type=Path, required=True, help="the bgr checkpoint directory to write")
    parser.add_argument("--action-space", default="absolute_ee", help="absolute_ee | delta_ee | joint_position")
    parser.add_argument(
        "--calibration",
        type=Path,
        help="a `lerobot-bgr calibrate` output: its progress_ratio (and k, n_std, judge); a refused calibration "
        "(one that kept the paper's 1 and says why) is refused",
    )
    parser.add_argument(
        "--allow-refused-calibration",
        action="store_true",
        help="bundle a refused calibration all the same (its ratio is the paper's 1, whose false-trigger rate on "
        "your task is not known)",
    )
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="other bgr fields, JSON values (e.g. k=10 mode='\"bgr_no_skew\"' recovery.max_steps=60)",
    )
    parser.add_argument(
        "--push-to-hub",
        metavar="OWNER/NAME",
        help="also push the bundle to this hub model repo (the same files as --out, base/ and value/ included)",
    )


def _overrides(pairs: list[str]) -> dict:
    out: dict = {}
    for pair in pairs:
        if "=" not in pair:
            raise SystemExit(f"--set {pair!r}: expected FIELD=VALUE")
        key, raw = pair.split("=", 1)
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw  # a bare string
        *parts, last = key.split(".")
        node = out
        for p in parts:
            node = node.setdefault(p, {})
        node[last] = value
    return out


def bundle(
    base: str,
    value: str,
    out: Path,
    action_space: str = "absolute_ee",
    overrides: dict | None = None,
    push_to_hub: str | None = None,
) -> Path:
    """Build the bgr policy over ``base`` and ``value`` (their own features), save it to ``out`` and, given a
    repo id, push it there (LeRobot's ``push_to_hub``: the files of ``save_pretrained``)."""
    from lerobot_bgr_tools.factory import policy_config
    from lerobot_policy_bgr.bgr.configuration_bgr import make_bgr_config
    from lerobot_policy_bgr.bgr.modeling_bgr import BGRPolicy
    from lerobot_policy_bgr.checkpoint_safety import local_checkpoint

    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"--out {out} exists and is not empty")
    base, value = local_checkpoint(base), local_checkpoint(value)
    base_cfg, value_cfg = policy_config(base), policy_config(value)
    inputs = {**value_cfg.input_features, **base_cfg.input_features}
    overrides = overrides or {}
    space = {"type": action_space, **overrides.pop("action_space", {})}
    cfg = make_bgr_config(
        {"action_space": space},
        overrides,
        device="cpu",
        base_policy_path=str(base),
        value_policy_path=str(value),
        input_features=inputs,
        output_features=dict(base_cfg.output_features),
    )
    policy = BGRPolicy(cfg)
    policy.save_pretrained(out)
    if push_to_hub:
        policy.push_to_hub(push_to_hub)
    return out


def calibration_overrides(path: Path, allow_refused: bool = False) -> dict:
    """The bgr fields a ``lerobot-bgr calibrate`` output sets: its ratio and the monitor settings it is for."""
    try:
        cal = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"--calibration {path}: cannot read it ({e})") from None
    missing = [k for k in ("progress_ratio", "k", "n_std") if k not in cal]
    if missing:
        raise SystemExit(f"--calibration {path} has no {', '.join(missing)}: is it a `lerobot-bgr calibrate` output?")
    if cal.get("reason") and not allow_refused:
        raise SystemExit(
            f"--calibration {path} was refused ({cal['reason']}): it keeps the paper's progress_ratio 1, whose "
            f"false-trigger rate on this task is not known; fix what it names, or --allow-refused-calibration"
        )
    return {"progress_ratio": cal["progress_ratio"], "k": cal["k"], "n_std": cal["n_std"]} | (
        {"judge": cal["judge"]} if "judge" in cal else {}
    )


def run(args: argparse.Namespace) -> Path:
    overrides = _overrides(args.set)
    if args.calibration is not None:
        overrides = {**calibration_overrides(args.calibration, args.allow_refused_calibration), **overrides}
    out = bundle(args.base, args.value, args.out, args.action_space, overrides, args.push_to_hub)
    print(f"wrote the bgr checkpoint {out}: lerobot-eval --policy.path={out} ...")
    if args.push_to_hub:
        print(f"pushed it to {args.push_to_hub}: lerobot-eval --policy.path={args.push_to_hub} ...")
    return out
