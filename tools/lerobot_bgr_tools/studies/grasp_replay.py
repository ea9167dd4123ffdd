"""What the grasp- and obstruction-aware rules would do, replayed on recorded base rollouts.

    OMP_NUM_THREADS=1 python benchmarks/grasp_replay.py --env bgr_caddy --progress-ratio 0.722 \\
        --value benchmarks/checkpoints/quick/models/bgr_caddy/seed0/value/checkpoints/last/pretrained_model \\
        --rollouts train=benchmarks/checkpoints/quick/rollouts/bgr_caddy/heldout_train \\
                   test=benchmarks/checkpoints/quick/rollouts/bgr_caddy/heldout_test \\
        --out benchmarks/results/grasp_replay/bgr_caddy.json

The rollouts are ``lerobot-bgr record-rollouts`` outputs (the base policy alone, its actions and states, whether
it succeeded, and the step the env first flagged a failure: on CaddyGrasp-test a barrier touched, on
SimObjectLift a grasp closed on nothing). The monitor (``k``, ``n_std``, ``--progress-ratio``) is replayed on the
value head's trace of each, under the two ``--policy.judge`` rules:

* ``always`` (the paper): the first trigger anywhere;
* ``before_grasp``: the first trigger at a step no grasp had been commanded before (the gripper
  ``--grasp-threshold`` or more from ``--gripper-open``, as the step loop judges it), so a failed grasp is
  left to the base;
* ``before_grasp_or_obstructed@L``: also after the grasp once the robot's lag behind its commands exceeded ``L``
  (``--obstruction-lag``; the monitor reads every value either way, as the policy's does).

Per split: the successes each rule cuts (the base went on to succeed), and the flagged failures it catches after
their onset, with the delay. For the ``always`` rule's triggers it also says what each ``--policy.skew.avoid``
rule would remember: whether the attempt had commanded a grasp, and its largest command-to-position lag up to
the trigger (``obstructed`` remembers it above ``--obstruction-lag``), split by whether the env had flagged a
failure by then: a rule that tells a blocked approach (flagged on CaddyGrasp-test) from a failed grasp remembers
the first and not the second.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_bgr.action_space import ActionSpace
from lerobot_bgr.progress import upper_bound_unchecked
from lerobot_bgr.step_loop import attempt_signals
from lerobot_bgr_tools.rollouts import episode_arrays, load_rollouts, rollout_traces


def attempt(actions: np.ndarray, states: np.ndarray, args) -> tuple[np.ndarray, np.ndarray]:
    """The step loop's own per-step signals for one recorded rollout
    (:func:`lerobot_bgr.step_loop.attempt_signals`, absolute end-effector targets): ``[T]`` whether an action
    before each step commanded a grasp (the gripper ``--grasp-threshold`` or more from ``--gripper-open``), and
    ``[T]`` the largest lag up to each step between a commanded target and the position observed one step later."""
    space = ActionSpace(
        "absolute_ee", actions.shape[1], states.shape[1], tuple(args.position_dims), tuple(args.position_dims),
        gripper=args.gripper_dim % actions.shape[1], gripper_open=args.gripper_open,
        grasp_threshold=args.grasp_threshold,
    )  # fmt: skip
    grasped, lag = attempt_signals(space, torch.as_tensor(actions), torch.as_tensor(states))
    return grasped.numpy(), lag.double().numpy()


def shortfalls(trace, monitor: dict) -> np.ndarray:
    """``[T]`` bool: where the progress test finds a confident shortfall, its history never restarted (what a
    monitor that reads every value but may not trigger at every step sees)."""
    k = monitor["k"]
    out = np.zeros(len(trace), bool)
    if len(trace) > k:
        ub = upper_bound_unchecked(trace[k:].double(), trace[:-k].double(), monitor["n_std"])
        thr = monitor["progress_ratio"] * k * monitor["expected_progress_per_step"]
        out[k:] = (ub < thr).numpy()
    return out


def first_allowed(short: np.ndarray, allowed: np.ndarray) -> int | None:
    hit = np.flatnonzero(short & allowed)
    return int(hit[0]) if hit.size else None


def replay(trace, actions, states, monitor: dict, args) -> dict:
    """The first trigger under each judge rule (``before_grasp_or_obstructed@L`` for each ``--obstruction-lag``),
    and at the paper's first trigger whether the attempt had grasped and its largest lag."""
    grasped, lag = attempt(actions, states, args)
    hit = np.flatnonzero(grasped)
    g = int(hit[0]) - 1 if hit.size else None  # the step whose action commanded the grasp
    short = shortfalls(trace, monitor)
    t_always = first_allowed(short, np.ones(len(trace), bool))  # a monitor's first trigger: no restart before it
    before = ~grasped
    rules = {"always": t_always, "before_grasp": first_allowed(short, before)}
    for x in args.obstruction_lag:
        rules[f"before_grasp_or_obstructed@{x}"] = first_allowed(short, before | (lag > x))
    at = {}
    if t_always is not None:
        at = {"grasped": bool(grasped[t_always]), "lag": float(lag[t_always])}
    return {"grasp_step": g, **rules, "trigger": at}


def summarise(rows: list[dict], lag_thresholds: list[float]) -> dict:
    out = {}
    successes = [r for r in rows if r["success"]]
    flagged = [r for r in rows if r["onset"] is not None]
    for rule in [key for key in rows[0] if key == "always" or key.startswith("before_grasp")]:
        delays = [r[rule] - r["onset"] for r in flagged if r[rule] is not None and r[rule] >= r["onset"]]
        out[rule] = {
            "successes": len(successes),
            "successes_cut": sum(r[rule] is not None for r in successes),
            "flagged": len(flagged),
            "caught_after_onset": len(delays),
            "caught_before_onset": sum(r[rule] is not None and r[rule] < r["onset"] for r in flagged),
            "delay_mean": float(np.mean(delays)) if delays else None,
        }
    triggered = [r for r in rows if r["always"] is not None]
    for kind, pick in (("flagged", lambda r: r["onset"] is not None and r["onset"] <= r["always"]),
                       ("unflagged", lambda r: r["onset"] is None or r["onset"] > r["always"])):  # fmt: skip
        sel = [r["trigger"] for r in triggered if pick(r)]
        out[f"triggers_{kind}"] = {
            "n": len(sel),
            "remembered_by_before_grasp": sum(not t["grasped"] for t in sel),
            "remembered_by_obstructed": {str(x): sum(t["lag"] > x for t in sel) for x in lag_thresholds},
            "lag_median": float(np.median([t["lag"] for t in sel])) if sel else None,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", required=True)
    ap.add_argument("--value", type=Path, required=True, help="the bgr_value checkpoint")
    ap.add_argument("--rollouts", nargs="+", required=True, help="name=record-rollouts output")
    ap.add_argument("--progress-ratio", type=float, required=True, help="the monitor's ratio (the benchmark's)")
    ap.add_argument("--k", type=int, default=20)
    ap.add_argument("--n-std", type=float, default=2.0)
    ap.add_argument("--gripper-dim", type=int, default=-1, help="action dim of the gripper")
    ap.add_argument("--gripper-open", type=float, default=-1.0,
                    help="as --policy.action_space.gripper_open (default: the Franka's, closed at +1)")  # fmt: skip
    ap.add_argument("--grasp-threshold", type=float, default=1.0,
                    help="as --policy.action_space.grasp_threshold (default: half the Franka gripper's [-1, 1] span; "
                    "give half the demos' span on another robot, e.g. 0.5 on SO-101's [0, 1])")  # fmt: skip
    ap.add_argument("--position-dims", type=int, nargs="+", default=[0, 1, 2], help="action and state dims")
    ap.add_argument("--obstruction-lag", type=float, nargs="+", default=[0.035, 0.045, 0.06],
                    help="values of --policy.skew.obstruction_lag to replay")  # fmt: skip
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    result = {"env": args.env, "value": str(args.value), "args": {k: str(v) for k, v in vars(args).items()}}
    for spec in args.rollouts:
        name, _, folder = spec.partition("=")
        dataset, outcomes = load_rollouts(Path(folder))
        traces, rate = rollout_traces(args.value, dataset)
        monitor = {"expected_progress_per_step": rate, "k": args.k, "n_std": args.n_std,
                   "progress_ratio": args.progress_ratio, "num_bins": traces[0].shape[-1]}  # fmt: skip
        rows = []
        for i, (trace, (acts, states)) in enumerate(zip(traces, episode_arrays(dataset), strict=True)):
            row = replay(trace, acts, states, monitor, args)
            rows.append(row | {"success": outcomes["success"][i], "onset": outcomes["first_failure_step"][i]})
        result[name] = summarise(rows, args.obstruction_lag) | {"rollouts": folder, "episodes": rows}
        s = result[name]
        for rule in [key for key in s if key == "always" or key.startswith("before_grasp")]:
            r = s[rule]
            delay = "–" if r["delay_mean"] is None else f"{r['delay_mean']:.1f}"
            print(f"{name} judge={rule}: cuts {r['successes_cut']} of {r['successes']} successes; catches "
                  f"{r['caught_after_onset']} of {r['flagged']} flagged failures after their onset (mean delay "
                  f"{delay}), {r['caught_before_onset']} before it")  # fmt: skip
        for kind in ("flagged", "unflagged"):
            t = s[f"triggers_{kind}"]
            if t["n"]:
                obs = ", ".join(f"lag > {x}: {n}" for x, n in t["remembered_by_obstructed"].items())
                print(f"{name} judge=always, {t['n']} triggers in {kind} attempts: avoid=before_grasp remembers "
                      f"{t['remembered_by_before_grasp']}, avoid=obstructed {obs}; "
                      f"median lag {t['lag_median']:.3f}")  # fmt: skip
    result["seconds"] = time.time() - t0
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
