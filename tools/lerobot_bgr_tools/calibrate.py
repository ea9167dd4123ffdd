"""``lerobot-bgr calibrate``: pick ``progress_ratio`` for a trained base + value head from base rollouts.

The bare base policy runs on the env's ``train`` variant with the value head read at every step; the
successful rollouts set the ratio (:func:`lerobot_bgr.calibration.calibrate_progress_ratio`, or with
``--target-false-trigger-rate`` the split-conformal rule). ``--rollouts`` calibrates from base rollouts recorded
before (``lerobot-bgr record-rollouts`` on ``train``) instead of rolling out again: on a robot, rollouts are
the expensive part, and one recording serves every value head and monitor setting. ``--shadow`` calibrates a
bgr checkpoint from the telemetry of a shadow run (``--policy.judge=never``) on the user's own robot or env,
where the monitor logged what it would have done (:mod:`lerobot_bgr_tools.shadow`). Use the printed
value with ``lerobot-eval --policy.type=bgr ... --policy.progress_ratio=<ratio>``. This is a departure from the
paper, which compares with the experts' pace (ratio 1); see docs/method.md, "Choices the paper leaves open".
"""

from __future__ import annotations

import argparse
import contextlib
import io
from pathlib import Path
from types import SimpleNamespace

from lerobot_bgr.rules import DEFAULT_FALSE_TRIGGER_RATE, JUDGE_RULES
from lerobot_bgr_tools.calibration_report import write_record


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from lerobot_bgr_envs.tasks import TASKS

    # --base / --value / --env are required unless --shadow (checked in run: argparse cannot say "unless")
    parser.add_argument("--base", default=None, help="trained diffusion checkpoint (pretrained_model dir)")
    parser.add_argument("--value", default=None, help="trained bgr_value checkpoint (pretrained_model dir)")
    parser.add_argument("--env", default=None, choices=sorted(TASKS), help="env type; its train variant is rolled out")
    parser.add_argument(
        "--shadow",
        type=Path,
        default=None,
        help="calibrate from a shadow run's telemetry (--policy.judge=never --policy.telemetry_path=<this file>) "
        "instead of new rollouts: needs --policy and --successful-episodes, not --base / --value / --env",
    )
    parser.add_argument("--policy", default=None, help="with --shadow: the bgr checkpoint (dir or hub id) that ran it")
    parser.add_argument(
        "--successful-episodes",
        default=None,
        help="with --shadow: which of its episodes succeeded: 'all', indices and ranges ('0,2,5-9'; numbered as "
        "lerobot-eval numbers them), or lerobot-eval's eval_info.json",
    )
    parser.add_argument("--out", type=Path, required=True, help="where the calibration (JSON) is written")
    # None, not their values, by default: with --rollouts any given value is refused, even one equal to the default
    parser.add_argument("--episodes", type=int, default=None, help="base rollouts (their successes are used; 32)")
    parser.add_argument(
        "--seed", type=int, default=None, help="first start-state seed (keep it off eval seeds; 200000)"
    )
    parser.add_argument("--horizon", type=int, default=None, help="policy steps per rollout (default: the task's)")
    parser.add_argument("--k", type=int, default=None, help="monitor look-back (default: the task's bgr setting)")
    parser.add_argument("--n-std", type=float, default=None, help="monitor upper bound width (default: 2, the paper's)")
    parser.add_argument(
        "--quantile", type=float, default=0.0,
        help="with --target-false-trigger-rate none: fraction of slow successes allowed to be cut",
    )  # fmt: skip
    parser.add_argument(
        "--margin", type=float, default=0.9,
        help="with --target-false-trigger-rate none: factor below the spared rollouts' minimum",
    )  # fmt: skip
    parser.add_argument(
        "--target-false-trigger-rate",
        type=_false_trigger_rate,
        default=DEFAULT_FALSE_TRIGGER_RATE,
        help=f"alpha: the split-conformal ratio under which a new successful attempt is cut with chance <= this "
        f"(default {DEFAULT_FALSE_TRIGGER_RATE}; needs >= 1/alpha - 1 successful rollouts, else the calibration is "
        f"refused and says why); 'none': the quantile rule of --quantile / --margin instead, which states no rate",
    )
    parser.add_argument(
        "--confidence",
        type=float,
        default=None,
        help="with --target-false-trigger-rate: hold the rate with this probability for this calibration (the "
        "training-conditional rule, e.g. 0.9; needs more rollouts) instead of on average over calibrations",
    )
    parser.add_argument(
        "--rollouts",
        type=Path,
        default=None,
        help="calibrate from a record-rollouts output of this --base on --env's train variant instead of new "
        "rollouts (the recording fixes --episodes, --seed and --horizon: giving them is refused)",
    )
    parser.add_argument(
        "--judge",
        default="always",
        choices=list(JUDGE_RULES),
        help=f"the --policy.judge rule the ratio is for ({', '.join(JUDGE_RULES)}): each successful rollout is "
        "scored only at the steps that rule lets the monitor trigger at (default: always, the paper's)",
    )
    parser.add_argument(
        "--obstruction-lag",
        type=float,
        default=None,
        help="--policy.action_space.obstruction_lag (state units), for --judge=before_grasp_or_obstructed",
    )
    parser.add_argument(
        "--grasp-threshold",
        type=float,
        default=None,
        help="--policy.action_space.grasp_threshold, for the before_grasp rules (default: the policy's: half the "
        "demos' gripper span)",
    )
    parser.add_argument("--batch-size", type=int, default=8)


def _rate(monitor: dict) -> float:
    if monitor["expected_progress_per_step"] is None:
        raise ValueError(
            "the value head records no demo length (not trained by this plugin): "
            "set --policy.expected_progress_per_step"
        )
    return monitor["expected_progress_per_step"]


def calibration_record(
    outcomes,
    traces,
    monitor: dict,
    *,
    quantile=0.0,
    margin=0.9,
    target_rate=None,
    judged=None,
    judge="always",
    confidence=None,
) -> dict:
    """What the results keep: the ratio, what it came from, or why the paper's 1 stays.

    ``monitor`` is the policy's :meth:`~lerobot_policy_bgr.bgr.modeling_bgr.BGRPolicy.monitor_kwargs`;
    ``judged``, one mask per episode (or None for every step), the steps the ``judge`` rule lets it trigger at.
    """
    from lerobot_bgr.calibration import rollout_scores

    k, n_std, rate = monitor["k"], monitor["n_std"], _rate(monitor)
    record = {
        "seeds": [o.seed for o in outcomes],
        "base_success": sum(o.success for o in outcomes) / len(outcomes),
        "k": k,
        "n_std": n_std,
        "expected_progress_per_step": rate,
        "judge": judge,
    }
    won = [o.success for o in outcomes]
    successes = [t for t, ok in zip(traces, won, strict=True) if ok]
    masks = None if judged is None else [m for m, ok in zip(judged, won, strict=True) if ok]
    scores = rollout_scores(successes, k, n_std, rate, masks)
    return record | rule_record(scores, target_rate=target_rate, quantile=quantile, margin=margin,
                                confidence=confidence)  # fmt: skip


def rule_record(scores, *, target_rate=None, quantile=0.0, margin=0.9, confidence=None) -> dict:
    """The ratio the successful rollouts' ``scores`` give under the conformal rule at ``target_rate`` (or, with
    None, the quantile rule), or the paper's 1 with the reason and the scores where the rule refuses."""
    from lerobot_bgr.calibration import conformal_ratio_from_scores, quantile_ratio_from_scores

    try:
        if target_rate is not None:
            cal = conformal_ratio_from_scores(
                scores, target_false_trigger_rate=target_rate, margin=margin, confidence=confidence
            )
        else:
            cal = quantile_ratio_from_scores(scores, quantile=quantile, margin=margin)
        return cal.to_dict()
    except ValueError as err:
        # the scores that made the rule refuse, so that a refused calibration can be read (or redone by hand)
        return {"progress_ratio": 1.0, "n_rollouts": len(scores), "n_used": 0, "reason": str(err),
                "per_rollout_min_ratio": list(scores)}  # fmt: skip


def _false_trigger_rate(text: str) -> float | None:
    """``--target-false-trigger-rate``: a rate in (0, 1), or ``none`` for the quantile rule."""
    if text.strip().lower() == "none":
        return None
    try:
        rate = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a rate in (0, 1) or 'none', got {text!r}") from None
    if not 0 < rate < 1:
        raise argparse.ArgumentTypeError(f"expected a rate in (0, 1) or 'none', got {text!r}")
    return rate


def run(args: argparse.Namespace) -> dict:
    """``lerobot-bgr calibrate``: the parsed flags passed to :func:`calibrate` (or, with ``--rollouts``,
    :func:`calibrate_from_rollouts`)."""
    if args.confidence is not None and args.target_false_trigger_rate is None:
        raise SystemExit("--confidence qualifies --target-false-trigger-rate: not with the quantile rule ('none')")
    if args.shadow is not None:
        return _run_shadow(args)
    if given := [f for f in ("policy", "successful_episodes") if getattr(args, f) is not None]:
        raise SystemExit(f"--{given[0].replace('_', '-')} is for --shadow only")
    if missing := [f"--{f}" for f in ("base", "value", "env") if getattr(args, f) is None]:
        raise SystemExit(f"calibrate needs {', '.join(missing)} (or --shadow <log> --policy <bgr checkpoint>)")
    if args.rollouts is not None:
        given = [f for f, v in (("--episodes", args.episodes), ("--seed", args.seed), ("--horizon", args.horizon))
                 if v is not None]  # fmt: skip
        if given:  # the recording fixed them: refuse rather than ignore them
            raise SystemExit(f"--rollouts uses the recording's own episodes: drop {', '.join(given)}")
        return calibrate_from_rollouts(
            args.base, args.value, args.env, args.rollouts, args.out, k=args.k, n_std=args.n_std,
            quantile=args.quantile, margin=args.margin, target_false_trigger_rate=args.target_false_trigger_rate,
            confidence=args.confidence, **judge_args(args),
        )  # fmt: skip
    return calibrate(
        args.base,
        args.value,
        args.env,
        args.out,
        **{k: v for k in ("episodes", "seed") if (v := getattr(args, k)) is not None},  # else calibrate's defaults
        **{k: getattr(args, k) for k in ("horizon", "k", "n_std", "quantile", "margin")},
        batch_size=args.batch_size,
        target_false_trigger_rate=args.target_false_trigger_rate,
        confidence=args.confidence,
        **judge_args(args),
    )


def _run_shadow(args: argparse.Namespace) -> dict:
    """``calibrate --shadow``: the log holds the rollouts and the checkpoint the monitor, so every flag that would
    choose either is refused rather than ignored."""
    from lerobot_bgr_tools.shadow import calibrate_from_shadow

    chosen = {"--base": args.base, "--value": args.value, "--env": args.env, "--rollouts": args.rollouts,
              "--episodes": args.episodes, "--seed": args.seed, "--horizon": args.horizon, "--k": args.k,
              "--n-std": args.n_std, "--grasp-threshold": args.grasp_threshold}  # fmt: skip
    if given := [f for f, v in chosen.items() if v is not None]:
        raise SystemExit(f"--shadow: the log and --policy fix the rollouts and the monitor; drop {', '.join(given)}")
    if args.policy is None or args.successful_episodes is None:
        raise SystemExit("--shadow needs --policy (the bgr checkpoint that ran it) and --successful-episodes")
    try:
        return calibrate_from_shadow(
            args.policy, args.shadow, args.successful_episodes, args.out, quantile=args.quantile, margin=args.margin,
            target_false_trigger_rate=args.target_false_trigger_rate, confidence=args.confidence, judge=args.judge,
            obstruction_lag=args.obstruction_lag,
        )  # fmt: skip
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(f"calibrate --shadow: {e}") from None


def judge_args(args: argparse.Namespace) -> dict:
    return {"judge": args.judge, "obstruction_lag": args.obstruction_lag, "grasp_threshold": args.grasp_threshold}


def judge_overrides(judge: str, obstruction_lag: float | None, grasp_threshold: float | None) -> dict:
    """BGRConfig overrides for a ``judge`` rule, so the policy built for calibration checks them as
    ``lerobot-eval`` would (an unknown rule, a rule that needs a gripper or an ``obstruction_lag``)."""
    given = (("obstruction_lag", obstruction_lag), ("grasp_threshold", grasp_threshold))
    space = {k: v for k, v in given if v is not None}
    return {"judge": judge} | ({"action_space": space} if space else {})


def calibrate(
    base: str,
    value: str,
    env: str,
    out: Path,
    *,
    episodes: int = 32,
    seed: int = 200_000,
    horizon: int | None = None,
    k: int | None = None,
    n_std: float | None = None,
    quantile: float = 0.0,
    margin: float = 0.9,
    batch_size: int = 8,
    target_false_trigger_rate: float | None = DEFAULT_FALSE_TRIGGER_RATE,
    confidence: float | None = None,
    judge: str = "always",
    obstruction_lag: float | None = None,
    grasp_threshold: float | None = None,
) -> dict:
    """Roll the bare ``base`` out ``episodes`` times on ``env``'s train variant with the ``value`` head read
    every step, pick ``progress_ratio`` from the successful rollouts, and write the record to ``out`` (JSON).
    With a ``judge`` rule (beyond the paper) each rollout is scored only where that rule lets the monitor
    trigger, from the grasp and lag signals the step loop recorded at each step."""
    import torch

    from lerobot_bgr_envs.tasks import TASKS
    from lerobot_bgr_tools.evaluate import evaluate
    from lerobot_bgr_tools.factory import make_bgr_policy, make_env_fn, policy_config, trained_obs

    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    torch.set_num_threads(1)
    base_cfg = policy_config(base)
    obs = trained_obs(base_cfg)  # the observation the base was trained on
    monitor = {name: v for name, v in (("k", k), ("n_std", n_std)) if v is not None}
    with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints a line per weights file
        policy, pre, post = make_bgr_policy(
            env, "train", base, value, "base",
            {"record_values": True} | monitor | judge_overrides(judge, obstruction_lag, grasp_threshold), **obs,
        )  # fmt: skip
    _rate(policy.monitor_kwargs())  # before the rollouts, not after
    seeds = list(range(seed, seed + episodes))
    traces: list = []
    signals: list = []
    torch.manual_seed(0)
    outcomes = evaluate(
        policy,
        pre,
        post,
        make_env_fn(env, "train", **obs),
        seeds,
        horizon=horizon or TASKS[env].horizon,
        batch_size=batch_size,
        desc=f"{env}/train base rollouts",
        value_traces=traces,
        attempt_traces=signals,
    )
    record = calibration_record(
        outcomes, traces, policy.monitor_kwargs(), quantile=quantile, margin=margin,
        target_rate=target_false_trigger_rate, judged=[policy.judged_steps(g, lag) for g, lag in signals],
        judge=judge, confidence=confidence,
    )  # fmt: skip
    record |= {"base": base, "value": value, "env": env} | judge_record(policy)
    return write_record(record, out)


def judge_record(policy) -> dict:
    """The judge rule's settings a calibration was made for (the record says what the ratio is valid with)."""
    space, built = policy.config.action_space, policy.action_space  # built: the threshold derived from the demos
    threshold = built.grasp_threshold if built is not None else space.grasp_threshold
    return {"obstruction_lag": space.obstruction_lag, "grasp_threshold": threshold}


def calibrate_from_rollouts(
    base: str,
    value: str,
    env: str,
    rollouts: Path,
    out: Path,
    *,
    k: int | None = None,
    n_std: float | None = None,
    quantile: float = 0.0,
    margin: float = 0.9,
    target_false_trigger_rate: float | None = DEFAULT_FALSE_TRIGGER_RATE,
    confidence: float | None = None,
    judge: str = "always",
    obstruction_lag: float | None = None,
    grasp_threshold: float | None = None,
) -> dict:
    """As :func:`calibrate`, from base rollouts recorded before (a :func:`~lerobot_bgr_tools.rollouts.record_rollouts`
    output of ``base`` on ``env``'s ``train`` variant): the ``value`` head is read over their frames, which are
    the observations it reads online, so the traces are those a live calibration would record. Rollouts on
    another env or variant are refused (on ``test`` they would show the monitor the perturbation it is judged
    on)."""
    from lerobot_bgr.step_loop import attempt_signals
    from lerobot_bgr_tools.factory import make_bgr_policy, policy_config, trained_obs
    from lerobot_bgr_tools.rollouts import episode_arrays, load_rollouts, rollout_traces

    dataset, outcomes = load_rollouts(Path(rollouts))
    if outcomes.get("env") != env or outcomes.get("variant") != "train":
        raise ValueError(
            f"{rollouts} holds rollouts on {outcomes.get('env')}/{outcomes.get('variant')}: calibrate on {env}/train"
        )
    obs = trained_obs(policy_config(base))
    monitor = {name: v for name, v in (("k", k), ("n_std", n_std)) if v is not None}
    with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints a line per weights file
        policy, _, _ = make_bgr_policy(
            env, "train", base, value, "base", monitor | judge_overrides(judge, obstruction_lag, grasp_threshold), **obs
        )
    kwargs = policy.monitor_kwargs()
    _rate(kwargs)
    traces, _ = rollout_traces(Path(value), dataset)
    judged = None
    if judge != "always":  # the step loop's signals, recomputed from the recorded actions and states
        space = policy.action_space
        judged = [policy.judged_steps(*attempt_signals(space, a, s)) for a, s in episode_arrays(dataset)]
    episodes = [
        SimpleNamespace(seed=s, success=ok) for s, ok in zip(outcomes["seeds"], outcomes["success"], strict=True)
    ]
    record = calibration_record(
        episodes, traces, kwargs, quantile=quantile, margin=margin, target_rate=target_false_trigger_rate,
        judged=judged, judge=judge, confidence=confidence,
    )  # fmt: skip
    record |= {"base": base, "value": value, "env": env, "rollouts": str(rollouts)} | judge_record(policy)
    return write_record(record, out)
