"""Algorithm 1, one control step at a time, for a batch of envs: the loop every caller runs.

Per step and env: judge the step (value head -> progress monitor); on a trigger drop the queued chunk,
remember the failure point and start the recovery; while recovering, execute recovery actions; otherwise
execute the queued chunk, and when it runs out sample a new one — one chunk for an env with no remembered
failure, ``num_samples`` for the others, all in one call — and keep the one farthest from the env's
failures (Eq. skew, in the action space's position units divided by ``skew_scale``; ``skew_points`` says
which of a candidate's points are judged: all of them, the paper's, or beyond it where the chunk is going;
``avoid`` which failures are remembered: all, the paper's, or beyond it only those that came before the
attempt commanded a grasp, or those in which the robot lagged its commands by over ``obstruction_lag``;
``judge`` whether the test stops once an attempt commands a grasp (unless the robot lags), beyond it;
``first_chunks``, beyond it, how many chunks of each attempt after a failure are skewed, the rest drawn once:
all in :class:`~lerobot_bgr.skew.SkewOptions`, the judge rule in :data:`~lerobot_bgr.monitor.JUDGE_RULES`).

The loop runs no model: the caller passes a ``values(due)`` function that returns the value distributions of
the envs due a score (the controller's stride decides which) and a ``sample(env_ids, counts)`` function that
returns raw action chunks; how many chunks each env draws is decided here (:meth:`BGRStepLoop.num_candidates`).
The LeRobot ``bgr`` policy, the synthetic world of :mod:`lerobot_bgr.synthetic`
and the rerun view all go through :meth:`BGRStepLoop.step`, so they cannot drift apart.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_bgr.action_space import ActionSpace
from lerobot_bgr.algorithm import BGRController
from lerobot_bgr.rules import AVOID_RULES, JUDGE_RULES, check_rule
from lerobot_bgr.skew import SkewOptions, strategy_points
from lerobot_bgr.telemetry import StepRecord

SampleFn = Callable[[Tensor, Tensor], Tensor]  # (env_ids [n], counts [n]) -> raw chunks [sum(counts), H, A]
ValuesFn = Callable[[Tensor], "Tensor | None"]  # due [E] bool -> value distributions [E, B] (rows of due read)


@dataclass
class StepOutput:
    """What one step decided, for every env of the batch (rows of ``candidates`` are grouped per env in the
    order of ``sampled.nonzero()``, ``counts`` rows each)."""

    actions: Tensor  # [E, A] raw actions to execute now
    triggered: Tensor  # [E] bool: the monitor fired at this step
    recovering: Tensor  # [E] bool: this step's action is a recovery action
    sampled: Tensor  # [E] bool: a chunk was sampled at this step
    counts: Tensor  # [sum(sampled)] chunks sampled per sampling env
    candidates: Tensor | None  # [sum(counts), H, A] the sampled raw chunks
    points: Tensor | None  # [sum(counts), H, P] where each candidate takes the robot (state units)
    chosen: Tensor  # [E] index of the executed candidate, -1 where none was sampled
    records: list[StepRecord]


def attempt_signals(space: ActionSpace, actions: Tensor, states: Tensor) -> tuple[Tensor, Tensor]:
    """The loop's per-step attempt signals for one recorded single-attempt rollout (the base alone, no
    recovery): ``actions`` ``[T, A]`` raw, ``states`` ``[T, S]`` observed before each action.

    Returns ``grasped`` ``[T]`` (an action before step ``t`` commanded a grasp; all False without a gripper)
    and ``lag`` ``[T]`` (the largest gap up to ``t`` between a step's commanded position and the position
    observed one step later), exactly what :meth:`BGRStepLoop.step` judges step ``t`` with, so a calibration
    from recorded rollouts sees the masks a live rollout would."""
    actions, states = torch.as_tensor(actions).float(), torch.as_tensor(states).float()
    if actions.ndim != 2 or states.ndim != 2 or len(actions) != len(states):
        raise ValueError(f"need actions [T, A] and states [T, S] of one rollout, got {actions.shape}, {states.shape}")
    n = len(actions)
    grasped = torch.zeros(n, dtype=torch.bool)
    grasping = space.gripper_grasping(actions)
    if grasping is not None and n > 1:
        grasped[1:] = torch.cummax(grasping[:-1].int(), 0).values.bool()
    lag = torch.zeros(n)
    if n > 1:
        observed = space.observed_position(states)
        target = space.chunk_points(actions[:-1, None], observed[:-1])[:, 0]
        lag[1:] = torch.cummax((target - observed[1:]).norm(dim=-1), 0).values
    return grasped, lag


class BGRStepLoop:
    """Queues, cursors and the recovery hand-over around a :class:`BGRController` (see the module docstring)."""

    def __init__(
        self,
        controller: BGRController,
        space: ActionSpace,
        *,
        chunk_size: int,
        num_samples: int,
        skew: SkewOptions | None = None,
        skew_scale: Sequence[float] | Tensor | None = None,
        judge: str = "always",
        obstruction_lag: float | None = None,
    ) -> None:
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        if num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples}")
        skew = skew or SkewOptions()
        has_gripper = space.gripper is not None
        skew.validate(has_gripper=has_gripper, obstruction_lag=obstruction_lag)
        # the two rules, checked once here and applied every step
        self._judge = check_rule(JUDGE_RULES, judge, "--policy.judge", has_gripper=has_gripper,
                                 obstruction_lag=obstruction_lag)  # fmt: skip
        self._avoid = AVOID_RULES[skew.avoid]
        rec = controller.recovery
        rec_space = getattr(rec, "space", None)
        if rec_space is not None and rec_space.kind != space.kind:
            raise ValueError(f"the recovery acts in {rec_space.kind} actions, the loop in {space.kind}")
        scale = torch.ones(space.position_dim) if skew_scale is None else torch.as_tensor(skew_scale).float()
        if scale.shape != (space.position_dim,) or not (scale > 0).all():
            raise ValueError(f"skew scale must hold {space.position_dim} numbers > 0, got {scale.tolist()}")
        n = controller.num_envs
        self.controller, self.space, self.skew_scale = controller, space, scale
        self.chunk_size, self.num_samples = chunk_size, num_samples
        self.skew, self.judge, self.obstruction_lag = skew, judge, obstruction_lag
        # per env: has the current attempt (since the episode began or the last recovery) commanded a grasp?
        self.attempt_grasped = torch.zeros(n, dtype=torch.bool)
        # per env: the largest gap in the current attempt between a commanded position and the position observed
        # one step later (state units; telemetry: a robot held back by an obstacle lags its commands)
        self.attempt_lag = torch.zeros(n)
        # per env: chunks executed in the current attempt (``first_chunks``: only the first ones are skewed)
        self.attempt_chunks = torch.zeros(n, dtype=torch.long)
        self._prev_observed: Tensor | None = None
        self._prev_policy = torch.zeros(n, dtype=torch.bool)  # last step's action came from the policy
        self.queue = torch.zeros(n, chunk_size, space.action_dim)
        self.cursor = torch.full((n,), chunk_size, dtype=torch.long)  # == chunk_size: empty
        self.last_action: Tensor | None = None
        self.last_value_probs: Tensor | None = None  # what values() returned at the last step
        # envs whose observation history must restart (they recovered): the caller's business, set here
        self.fresh = torch.ones(n, dtype=torch.bool)

    @property
    def num_envs(self) -> int:
        return self.controller.num_envs

    @property
    def recovery(self):
        return self.controller.recovery

    def reset(self, env_ids=None) -> None:
        """A new episode for the listed envs (all by default)."""
        ids = torch.arange(self.num_envs) if env_ids is None else torch.as_tensor(env_ids).long().flatten()
        self.controller.reset(ids)
        self.cursor[ids] = self.chunk_size
        self.fresh[ids] = True
        self.attempt_grasped[ids] = False
        self.attempt_lag[ids] = 0.0
        self.attempt_chunks[ids] = 0
        self._prev_policy[ids] = False
        if self.last_action is not None:
            self.last_action[ids] = 0

    def num_candidates(self, env_ids: Tensor) -> Tensor:
        """How many chunks each listed env draws now (Algorithm 1, line 3): ``num_samples`` once it has a
        failure to avoid (full BGR) and, under ``skew.first_chunks``, only in its attempt's first chunks; else 1.
        The one place this is decided."""
        skewing = self.controller.has_failures(env_ids)
        if self.skew.first_chunks is not None:  # past an attempt's first chunks, the base's own single draw
            skewing &= self.attempt_chunks[env_ids] < self.skew.first_chunks
        return torch.where(skewing, self.num_samples, 1)

    def step(self, state: Tensor, values: ValuesFn | Tensor | None, sample: SampleFn) -> StepOutput:
        """One control step for every env: ``state`` ``[E, S]`` observed; ``values(due)`` returns the ``[E, B]``
        value distributions whose ``due`` rows the controller reads now (None where none is due; a tensor or
        None may be passed instead of the function)."""
        ctrl, sp, n = self.controller, self.space, self.num_envs
        state = torch.as_tensor(state).float()
        if state.shape[0] != n:
            raise ValueError(f"state holds {state.shape[0]} envs, the loop was built for {n}")
        value_probs = values(ctrl.values_due) if callable(values) else values
        self.last_value_probs = value_probs
        observed = sp.observed_position(state)
        recovery = self.recovery
        if recovery is not None:
            recovery.track(state[~recovery.active], (~recovery.active).nonzero().flatten())

        if self.last_action is not None and self._prev_observed is not None and self._prev_policy.any():
            target = sp.chunk_points(self.last_action[:, None], self._prev_observed)[:, 0]
            lag = (target - observed).norm(dim=-1)
            ids = self._prev_policy.nonzero().flatten()
            self.attempt_lag[ids] = torch.maximum(self.attempt_lag[ids], lag[ids])

        # Lines 6-10: judge the step; on a trigger drop the queue and start the recovery.
        grasped, lag = self.attempt_grasped.clone(), self.attempt_lag.clone()
        remember = self._avoid.mask(grasped, lag, self.obstruction_lag)
        judge = self._judge.mask(grasped, lag, self.obstruction_lag)
        triggered = ctrl.observe(
            value_probs, observed / self.skew_scale, state, self.last_action, remember=remember, judge=judge
        )
        self.cursor[triggered] = self.chunk_size
        self.attempt_grasped[triggered] = False  # the next attempt starts after the recovery
        self.attempt_lag[triggered] = 0.0
        self.attempt_chunks[triggered] = 0
        actions = torch.empty(n, sp.action_dim)
        recovering = ctrl.recovering.clone()
        outcomes = [""] * n
        if recovering.any():
            ids = recovering.nonzero().flatten()
            actions[ids] = recovery.next_action(ids, state[ids])
            self.fresh[ids] = True  # the base resumes from a fresh observation history
            for e in ids[~recovery.active[ids]].tolist():
                outcomes[e] = recovery.outcomes[e] or ""

        # Lines 3-4: a chunk for every env whose queue ran out, in one batched call.
        chosen = torch.full((n,), -1, dtype=torch.long)
        clearance = torch.full((n,), float("nan"))
        need = ~recovering & (self.cursor >= self.chunk_size)
        counts = torch.zeros(0, dtype=torch.long)
        chunks = points = None
        if need.any():
            ids = need.nonzero().flatten()
            counts = self.num_candidates(ids)
            self.attempt_chunks[ids] += 1
            chunks = sample(ids, counts).float()
            if chunks.shape[1:] != (self.chunk_size, sp.action_dim):
                raise ValueError(
                    f"sample returned chunks of shape {tuple(chunks.shape[1:])}, expected "
                    f"({self.chunk_size}, {sp.action_dim})"
                )
            points = sp.chunk_points(chunks, torch.repeat_interleave(observed[ids], counts, dim=0))
            start = torch.cumsum(counts, 0) - counts
            pick = start.clone()
            skewed = counts > 1
            if skewed.any():
                rows = (start[skewed].unsqueeze(1) + torch.arange(self.num_samples)).flatten()
                cands = points[rows].reshape(int(skewed.sum()), self.num_samples, self.chunk_size, -1)
                judged = strategy_points(cands, self.skew.points, self.skew.heading_gain)
                idx, clear = ctrl.choose(ids[skewed], judged / self.skew_scale, self.skew.min_distance)
                pick[skewed] = start[skewed] + idx
                chosen[ids[skewed]] = idx
                clearance[ids[skewed]] = clear
            chosen[ids[~skewed]] = 0
            self.queue[ids] = chunks[pick]
            self.cursor[ids] = 0
        acting = ~recovering
        if acting.any():
            ids = acting.nonzero().flatten()
            actions[ids] = self.queue[ids, self.cursor[ids]]
            self.cursor[ids] += 1
            grasping = sp.gripper_grasping(actions[ids])
            if grasping is not None:
                self.attempt_grasped[ids] |= grasping
        if not torch.isfinite(actions).all():
            bad = (~torch.isfinite(actions).all(-1)).nonzero().flatten().tolist()
            source = "recovery" if recovering[bad].all() else "base policy"
            raise ValueError(f"the {source} produced a non-finite action for env {bad}")
        self.last_action = actions.clone()
        self._prev_observed, self._prev_policy = observed.clone(), acting.clone()
        records = ctrl.records(chosen, clearance, triggered, outcomes, recovering, observed, grasped, lag)
        return StepOutput(actions, triggered, recovering, need, counts, chunks, points, chosen, records)
