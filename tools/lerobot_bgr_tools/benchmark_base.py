"""What the benchmark measures of a trained base before any BGR number: the monitor's calibration to the base's
pace (``progress_ratio`` from its successful rollouts on ``train``) and the base-quality gate (is this a base BGR
can help?). Both are bare-base rollouts on their own start states, run as the benchmark's evaluation jobs."""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_bgr_tools.benchmark_jobs import EvalJob, JobRunner
from lerobot_bgr_tools.benchmark_presets import Preset
from lerobot_bgr_tools.benchmark_training import log_line


def calibrate_models(
    env_type: str, models: dict, preset: Preset, first_seed: int, horizon: int, runner: JobRunner
) -> dict:
    """Per model seed: ``progress_ratio`` from successful base rollouts on ``train`` (lerobot_bgr.calibration).

    The rollouts use their own start states (``first_seed`` on), not the evaluation's. Where no base rollout
    succeeds there is nothing to calibrate on and the paper's ratio (1) stays, with the reason recorded.
    """
    seeds = list(range(first_seed, first_seed + preset.calibration_episodes))
    half = (len(seeds) + 1) // 2  # two jobs per model, so both workers help with one model seed
    parts = [p for p in (seeds[:half], seeds[half:]) if p]
    jobs = [
        EvalJob(env_type, "train", "base", seed, *models[seed], preset, part, horizon, {"record_values": True}, i)
        for seed in preset.model_seeds
        for i, part in enumerate(parts)
    ]
    done = runner(jobs)
    judge = preset.bgr_args.get("judge", "always")
    out = {}
    for seed in models:
        outcomes, traces, judged = [], [], []
        for i in range(len(parts)):
            o, (t, monitor, m) = done[("train", "base", seed, i)]  # monitor: as bgr will run it on this model
            outcomes += o
            traces += t
            judged += m
        record = benchmark_calibration(outcomes, traces, monitor, preset.calibration_target_rate, judged, judge)
        if "reason" in record:  # neither rule could set a ratio
            rule = f"the paper's: {record['reason']}"
        elif record.get("target_false_trigger_rate") is not None:
            rule = f"conformal, false-trigger rate <= {record['quantile']:.3f}"
        else:
            rule = "quantile-0 rule" + (f"; conformal refused: {c}" if (c := record.get("conformal_refused")) else "")
        log_line(
            f"{env_type} model {seed}: progress_ratio {record['progress_ratio']:.3f} ({rule}), from "
            f"{record['n_rollouts']} successful base rollouts on train ({len(seeds)} tried)"
        )
        out[seed] = record
    return out


def benchmark_calibration(
    outcomes, traces, monitor: dict, target_rate: float | None, judged=None, judge: str = "always"
) -> dict:
    """The benchmark's calibration record: the split-conformal ratio at ``target_rate`` where it can be
    certified, else the quantile-0 rule, with the conformal rule's reason kept under ``conformal_refused``.

    ``lerobot-bgr calibrate --target-false-trigger-rate`` refuses instead of falling back; the benchmark must
    run on, and the quantile-0 rule is the one it used before the conformal rule existed.
    """
    from lerobot_bgr_tools.calibrate import calibration_record

    rule = {"judged": judged, "judge": judge}  # the steps the preset's --policy.judge rule lets the monitor judge
    if target_rate is None:
        return calibration_record(outcomes, traces, monitor, **rule)
    record = calibration_record(outcomes, traces, monitor, target_rate=target_rate, **rule)
    if "reason" not in record:
        return record
    return calibration_record(outcomes, traces, monitor, **rule) | {"conformal_refused": record["reason"]}


def gate_models(
    env_type: str,
    variants: tuple[str, ...],
    models: dict,
    preset: Preset,
    first_seed: int,
    horizon: int,
    runner: JobRunner,
    ratio: dict,
    data: Path,
    env_fields: dict,
) -> dict:
    """Per model seed and perturbed variant: the base-quality gate (:mod:`lerobot_bgr_tools.base_gate`) from
    bare-base rollouts on held-out start states of ``train`` and of that variant, with the monitor as bgr will run
    it (the calibrated ``progress_ratio`` in ``ratio``); ``"passed"`` per model seed: every variant's gate."""
    from lerobot_bgr_tools.base_gate import gate_metrics

    seeds = list(range(first_seed, first_seed + preset.gate_episodes))
    perturbed = [v for v in variants if v != "train"] or ["train"]
    rolled = ["train", *[v for v in perturbed if v != "train"]]
    jobs = [  # each episode its own noise stream: the gate does not depend on how its episodes were batched
        EvalJob(
            env_type,
            v,
            "base",
            seed,
            *models[seed],
            preset,
            seeds,
            horizon,
            {"record_values": True} | ratio[seed],
            common_noise=True,
            env_fields=env_fields.get((env_type, v), {}),
        )  # fmt: skip
        for seed in preset.model_seeds
        for v in rolled
    ]
    done = runner(jobs)
    demo_length = expert_mean_length(data)
    out = {}
    for seed in preset.model_seeds:
        train_o, (train_t, monitor, train_m) = done[("train", "base", seed, 0)]
        per = {}
        for v in perturbed:
            test_o, (test_t, _, test_m) = done[(v, "base", seed, 0)]
            per[v] = gate_metrics(
                train_o, train_t, test_o, test_t, monitor, expert_mean_length=demo_length,
                train_judged=train_m, test_judged=test_m,
            )  # fmt: skip
            g = per[v]
            log_line(
                f"{env_type} model {seed} gate ({v}): {'passed' if g['passed'] else 'FAILED'}; success "
                f"{g['success']:.2f}, single-attempt {g['single_attempt_success']:.2f}, successes cut "
                f"{_fmt(g['successes_cut'])}, failures caught {_fmt(g['failures_caught'])}"
                + ("" if g["passed"] else f" ({'; '.join(g['failed'])})")
            )
        out[seed] = {"variants": per, "passed": all(g["passed"] for g in per.values())}
    return out


def expert_mean_length(data: Path) -> float:
    """The mean demo length (frames per episode) of the dataset at ``data``."""
    info = json.loads((data / "meta" / "info.json").read_text())
    return info["total_frames"] / info["total_episodes"]


def _fmt(x: float | None) -> str:
    return "–" if x is None else f"{x:.2f}"
