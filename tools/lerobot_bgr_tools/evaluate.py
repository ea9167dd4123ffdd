"""Matched-seed rollouts that record what lerobot-eval's eval_info.json does not: per-episode seeds,
recoveries, trigger times, and time to success with and without recovery steps.

The paper's horizon excludes recovery time (appendix "Simulation Evaluations"), so an episode ends after
``horizon`` policy (non-recovery) steps, or at success; ``max_total_steps`` caps the wall of recoveries.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector.utils import concatenate, create_empty_array
from lerobot.envs.utils import preprocess_observation
from lerobot.utils.constants import ACTION, REWARD
from tqdm import tqdm

from lerobot_bgr.telemetry import StepRecord
from lerobot_bgr_envs.recording import obs_to_frame


@dataclass
class EpisodeOutcome:
    seed: int
    success: bool
    steps: int  # control steps until success (or the end), recovery included
    policy_steps: int  # the same, recovery steps excluded (the paper's count)
    recoveries: int
    trigger_steps: list[int] = field(default_factory=list)
    # envs whose info has "failure" (the failure state began, e.g. blocked by a wall): for each trigger, the
    # steps since the current attempt's failure began; "unflagged" triggers came in attempts where the env
    # flagged no failure: an upper bound on false triggers, as a policy can also fail in ways the env does not
    # flag (on PointGoals the base policy sometimes stalls between two goals)
    detection_delays: list[int] = field(default_factory=list)
    unflagged_triggers: int = 0
    # the first step at which the env flagged a failure of the policy's attempt (None: never), e.g. to replay
    # a monitor on a base-mode value trace and measure its delay from there
    first_failure_step: int | None = None
    # where each attempt ended: the position BGR judged (its action space's position dims of the state) at each
    # trigger, and at the last step before success; the start's environment_state (object pose) to put them in
    # the object's frame
    attempt_points: list[list[float]] = field(default_factory=list)
    # per trigger (the same order): whether that attempt had commanded a grasp before it was cut (the
    # policy's ``grasp_threshold``), and whether the env had flagged a failure in it
    attempt_grasped: list[bool] = field(default_factory=list)
    attempt_flagged: list[bool] = field(default_factory=list)
    attempt_lag: list[float] = field(default_factory=list)  # its largest command-to-position gap (StepRecord)
    success_point: list[float] | None = None
    start_env_state: list[float] | None = None
    # how often the policy (not a recovery) commanded the gripper from open to a grasp: 1 on a success is a
    # single-attempt success (the base-quality gate, lerobot_bgr_tools.base_gate); 0 without a gripper
    gripper_closes: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def step_records(policy, seen: int, num_envs: int) -> list[StepRecord]:
    """The :class:`StepRecord` s of the step just taken (one per env), from the policy's telemetry of this
    rollout past its first ``seen`` records; ``[]`` for a policy that keeps none (a plain LeRobot policy)."""
    telemetry = getattr(policy, "telemetry", None)
    if telemetry is None:
        return []
    new = telemetry[seen:]
    if len(new) != num_envs or sorted(r.env_index for r in new) != list(range(num_envs)):
        raise ValueError(f"expected one step record per env ({num_envs}) after select_action, got {len(new)}")
    return sorted(new, key=lambda r: r.env_index)


def evaluate(
    policy,
    preprocessor,
    postprocessor,
    make_env: Callable[[], gym.Env],
    seeds: list[int],
    *,
    horizon: int,
    max_total_steps: int | None = None,
    batch_size: int = 8,
    task: str = "",
    desc: str = "eval",
    progress: Callable[[int], None] | None = None,
    value_traces: list | None = None,
    episode_frames: list | None = None,
    attempt_traces: list | None = None,
    common_noise: bool = False,
) -> list[EpisodeOutcome]:
    """Roll ``policy`` out once per seed, ``batch_size`` envs at a time (one policy reset per batch).

    ``progress`` (called with the number of episodes just finished) replaces the progress bar, for callers that
    run several evaluations at once and show one bar for all. ``value_traces``, a list, receives each episode's
    value distributions ``[steps, B]`` up to its end (a bgr policy with ``record_values``). ``episode_frames``, a
    list, receives each episode's frames as a LeRobot dataset would hold them (the observation acted on, the
    action the env was given, ``next.reward`` 1 on the step that succeeded and 0 elsewhere): the base policy's own
    rollouts, to write with :func:`lerobot_bgr_envs.recording.write_episodes`. ``attempt_traces``, a list,
    receives each episode's ``(grasped [steps] bool, lag [steps])``: the attempt signals the step loop judged
    each step with (:class:`StepRecord`), which decide where a ``--policy.judge`` rule lets the monitor trigger.

    ``common_noise`` gives each episode its own diffusion-noise stream seeded by its seed
    (:meth:`BGRPolicy.seed_noise`), so its rollout does not depend on the other episodes of its batch, and two
    methods evaluated on the same seeds act identically until they first draw differently (common random
    numbers: paired comparisons see the methods' difference, not their noise).

    What BGR did is read from the policy's :class:`StepRecord` stream only (``policy.telemetry``): triggers,
    recovery steps, and the positions it judged (where each attempt ended, and the successful one).
    """
    if attempt_traces is not None and getattr(policy, "telemetry", None) is None:
        raise ValueError("attempt_traces needs a policy that keeps step records (a bgr policy)")
    if common_noise and not callable(getattr(policy, "seed_noise", None)):
        raise ValueError("common_noise needs a policy with per-env noise streams (a bgr policy: seed_noise)")
    max_total = max_total_steps or 3 * horizon
    out: list[EpisodeOutcome] = []
    bar = tqdm(total=len(seeds), desc=desc, leave=False, disable=progress is not None)
    for start in range(0, len(seeds), batch_size):
        chunk = seeds[start : start + batch_size]
        n = len(chunk)
        # plain envs, not a gym vector env: only live envs step, so a finished episode costs no simulation and
        # never autoresets into a new one whose random draws would reach the batch's shared RNG
        envs = [make_env() for _ in chunk]
        space = envs[0].observation_space
        obs_list = [env.reset(seed=int(seed))[0] for env, seed in zip(envs, chunk, strict=True)]
        obs = concatenate(space, obs_list, create_empty_array(space, n))
        policy.reset()
        if common_noise:
            policy.seed_noise(chunk)
        done = np.zeros(n, bool)
        success = np.zeros(n, bool)
        steps = np.zeros(n, int)
        policy_steps = np.zeros(n, int)
        failure_since: list[int | None] = [None] * n
        first_failure: list[int | None] = [None] * n
        delays: list[list[int]] = [[] for _ in range(n)]
        unflagged_triggers = np.zeros(n, int)
        points: list[list[list[float]]] = [[] for _ in range(n)]
        grasped: list[list[bool]] = [[] for _ in range(n)]
        flagged: list[list[bool]] = [[] for _ in range(n)]
        lags: list[list[float]] = [[] for _ in range(n)]
        success_points: list[list[float] | None] = [None] * n
        start_env = obs["environment_state"].tolist() if "environment_state" in obs else [None] * n
        triggers: list[list[int]] = [[] for _ in range(n)]
        seen = 0  # records of this rollout already read
        frames: list[list[dict]] = [[] for _ in range(n)]
        signals: list[list[tuple[bool, float]]] = [[] for _ in range(n)]
        acts = getattr(policy, "action_space", None)  # a bgr policy's: its gripper dim and grasp threshold
        closes, grasping_before = np.zeros(n, int), np.zeros(n, bool)
        for _ in range(max_total):
            batch = preprocess_observation(obs)
            batch["task"] = [task] * n
            with torch.inference_mode():
                action = postprocessor(policy.select_action(preprocessor(batch))).numpy()
            records = step_records(policy, seen, n)
            seen += len(records)
            was_recovery = np.array([r.recovering for r in records], bool) if records else np.zeros(n, bool)
            for r in records:
                i = r.env_index
                if attempt_traces is not None and not done[i]:
                    signals[i].append((bool(r.grasped), float(r.attempt_lag)))
                if r.triggered and not done[i]:
                    triggers[i].append(int(steps[i]))
                    grasped[i].append(bool(r.grasped))
                    flagged[i].append(failure_since[i] is not None)
                    lags[i].append(float(r.attempt_lag))
                    if failure_since[i] is None:
                        unflagged_triggers[i] += 1
                    else:
                        delays[i].append(int(steps[i] - failure_since[i]))
                    failure_since[i] = None  # a new attempt starts
                    points[i].append(list(r.position))
            live = ~done
            grasping = acts.gripper_grasping(torch.as_tensor(action)) if acts is not None else None
            if grasping is not None:
                grasping = grasping.numpy()
                closes += grasping & ~grasping_before & live & ~was_recovery
                grasping_before = np.where(live, grasping, grasping_before)
            ended, now, failure = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
            for i in np.flatnonzero(live):  # finished envs keep their last observation (the policy is batched)
                if episode_frames is not None:
                    frames[i].append(obs_to_frame(obs_list[i]) | {ACTION: np.asarray(action[i], np.float32)})
                obs_list[i], _, term, trunc, info = envs[i].step(action[i])
                ended[i], now[i], failure[i] = term or trunc, info["is_success"], info.get("failure", False)
                if episode_frames is not None:
                    frames[i][-1][REWARD] = np.array([float(now[i])], np.float32)
            obs = concatenate(space, obs_list, create_empty_array(space, n))
            steps[live] += 1
            # a failure of the policy's attempt, not of the recovery motion
            for i in np.flatnonzero(failure & live & ~was_recovery):
                if failure_since[i] is None:
                    failure_since[i] = int(steps[i])
                if first_failure[i] is None:
                    first_failure[i] = int(steps[i])
            policy_steps[live & ~was_recovery] += 1
            for r in records:  # where the successful attempt was: the position judged at its last step
                if now[r.env_index]:
                    success_points[r.env_index] = list(r.position)
            success |= now
            done |= now | ended | (policy_steps >= horizon)
            if done.all():
                break
        for env in envs:
            env.close()
        if episode_frames is not None:
            episode_frames.extend(frames)
        if attempt_traces is not None:
            for sig in signals:
                attempt_traces.append(
                    (torch.tensor([g for g, _ in sig], dtype=torch.bool), torch.tensor([x for _, x in sig]))
                )
        if value_traces is not None:
            trace = policy.value_trace()  # [steps, n, B]; the policy kept acting for finished envs: cut at each end
            value_traces.extend(trace[: steps[i], i].clone() for i in range(n))
        for i, seed in enumerate(chunk):
            out.append(
                EpisodeOutcome(
                    seed=int(seed),
                    success=bool(success[i]),
                    steps=int(steps[i]),
                    policy_steps=int(policy_steps[i]),
                    recoveries=len(triggers[i]),
                    trigger_steps=triggers[i],
                    detection_delays=delays[i],
                    unflagged_triggers=int(unflagged_triggers[i]),
                    attempt_points=points[i],
                    attempt_grasped=grasped[i],
                    attempt_flagged=flagged[i],
                    attempt_lag=lags[i],
                    success_point=success_points[i],
                    start_env_state=start_env[i],
                    first_failure_step=first_failure[i],
                    gripper_closes=int(closes[i]),
                )
            )
        bar.update(n)
        if progress is not None:
            progress(n)
    bar.close()
    return out


def summarize(outcomes_per_model: list[list[EpisodeOutcome]], horizon: int) -> dict:
    """Mean and std over model seeds (the paper's protocol), per metric; failures count as the horizon."""

    def per_model(fn):  # models without a value (e.g. no detected failure) are left out; none -> None
        vals = np.array([fn(o) for o in outcomes_per_model], float)
        vals = vals[~np.isnan(vals)]
        if not len(vals):
            return {"mean": None, "std": None}
        return {"mean": float(vals.mean()), "std": float(vals.std(ddof=1)) if len(vals) > 1 else 0.0}

    n = sum(len(o) for o in outcomes_per_model)
    seeds = sorted({e.seed for o in outcomes_per_model for e in o})
    base = {"n_episodes": n, "n_models": len(outcomes_per_model), "seeds": seeds}
    return {
        "success": per_model(lambda o: np.mean([e.success for e in o])) | base,
        "time_to_success": per_model(lambda o: np.mean([e.policy_steps if e.success else horizon for e in o])) | base,
        "time_to_success_with_recovery": per_model(lambda o: np.mean([e.steps if e.success else horizon for e in o]))
        | base,
        "recoveries": per_model(lambda o: np.mean([e.recoveries for e in o])) | base,
        # steps from the start of a failure to its trigger (NaN where no failure was detected)
        "detection_delay": per_model(
            lambda o: (
                np.mean([d for e in o for d in e.detection_delays]) if any(e.detection_delays for e in o) else np.nan
            )
        )
        | base,
        "unflagged_triggers": per_model(lambda o: np.mean([e.unflagged_triggers for e in o])) | base,
    }
