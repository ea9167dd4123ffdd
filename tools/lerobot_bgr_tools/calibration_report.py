"""What a calibration record says to the person who made it: the record written as JSON, the ratio it chose and
why, and, when it is refused (not deployable), what to try next, loudly on stderr. Shared by ``lerobot-bgr
calibrate`` (live or from recorded rollouts) and ``lerobot-bgr calibrate --shadow`` (from a deployment log)."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def write_record(record: dict, out: Path) -> dict:
    """Write a calibration ``record`` to ``out`` (JSON) and say what it chose and how to use it."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1))
    if "reason" in record:
        why = record["reason"]
    elif record.get("target_false_trigger_rate") is not None:  # conformal: quantile holds the certified bound
        why = (f"split-conformal on {record['n_rollouts']} successful rollouts of {len(record['seeds'])}: a new "
               f"successful attempt is cut with chance <= {record['quantile']:.3f}")  # fmt: skip
    else:
        why = f"set by {record['n_used']} of {record['n_rollouts']} successful rollouts of {len(record['seeds'])}"
    print(f"progress_ratio {record['progress_ratio']:.3f} ({why}); wrote {out}")
    if "reason" in record:  # not deployable: bundle --calibration refuses it
        print(refusal_advice(record), file=sys.stderr)
        return record
    print(f"evaluate with: lerobot-eval --policy.type=bgr ... --policy.progress_ratio={record['progress_ratio']:.3f}")
    return record


def refusal_advice(record: dict) -> str:
    """What to try when a calibration is refused, by what refused it (printed loudly; the record keeps the paper's
    ratio 1 with the reason, and ``lerobot-bgr bundle --calibration`` refuses it unless told to)."""
    reason = record["reason"]
    tips = []
    if "needs at least" in reason or "no successful" in reason:
        tips.append("more base rollouts (--episodes), or a calibration set with more successes (the train variant)")
    if "lost progress with confidence" in reason or "every successful rollout" in reason:
        tips += [
            "a better value head: more training steps or demos; `lerobot-bgr value-report --calibration` shows where "
            "it loses progress in good episodes",
            "a failure-aware head (`lerobot-bgr record-rollouts` + --policy.learn_from_failures=true)",
            "a longer look-back (--k), which averages the value over more steps",
            "a judge rule that leaves a failed grasp to the base (--judge before_grasp), if the losses are re-grasps",
        ]
    tips = tips or ["read the reason above; `lerobot-bgr value-report` shows what the value head does"]
    return (
        "CALIBRATION REFUSED: "
        + reason
        + "\nnot deployable as it is (bundle --calibration refuses it); try:\n"
        + ("\n".join(f"  - {t}" for t in tips))
    )
