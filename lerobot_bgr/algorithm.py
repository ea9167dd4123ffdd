"""Algorithm 1 of the paper (BGR, novel-scenario deployment), per env and batched over envs.

    S_avoid <- {}
    while not successful:
        sample a_1..a_N ~ pi(. | s_{t-1})              # the policy adapter, N > 1 only once S_avoid != {}
        a* <- argmax_i min_{t,j} ||S_avoid_j - (a_i)_t||^2   # :meth:`BGRController.choose`  (Eq. skew)
        execute a*, observe s_t
        y <- V(s_t) + sum_m gamma^m r_{t-k+m}           # :meth:`BGRController.observe` via the trigger rule
        if V(s_{t-k}) > y:                             #   (:class:`~lerobot_bgr.monitor.ProgressMonitor`)
            recover to a neutral state                 # :mod:`lerobot_bgr.closed_loop` (or the open-loop retract)
            S_avoid <- S_avoid U {s_{t-1}}             # :class:`~lerobot_bgr.skew.AvoidanceMemory`

This module owns the decisions and the per-env state; it does not run models. The LeRobot ``bgr`` policy
feeds it value distributions and proprio states and asks it which chunk to execute. Choices the paper
leaves open and this implementation makes:

* the avoidance point is the proprio state *at the trigger step* in the subspace the chosen action dims live
  in (e.g. end-effector position), so Eq. skew compares like with like;
* the monitor is not fed while an env recovers, and its history restarts at the trigger, so the next attempt
  is judged only on its own states;
* after ``max_recoveries`` recoveries in an episode (the paper caps at 20) the trigger is no longer checked.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from lerobot_bgr.batch import env_index
from lerobot_bgr.monitor import IntervalRecovery, MonitorOptions, ProgressMonitor, Trigger
from lerobot_bgr.recovery import Recovery
from lerobot_bgr.skew import AvoidanceMemory, skew_select_batched
from lerobot_bgr.telemetry import StepRecord

Mode = Literal["base", "interval", "bgr_no_skew", "bgr"]
MODES: tuple[str, ...] = ("base", "interval", "bgr_no_skew", "bgr")


class BGRController:
    """Per-env trial-and-error state: trigger rule, recovery, avoidance set, recovery count."""

    def __init__(
        self,
        num_envs: int,
        *,
        trigger: Trigger | None,
        recovery: Recovery | None,
        avoid_dim: int,
        skew: bool,
        max_recoveries: int | None = 20,
        stride_phase: str = "staggered",
    ) -> None:
        MonitorOptions(max_recoveries=max_recoveries, stride_phase=stride_phase).validate()
        if trigger is not None:
            if trigger.num_envs != num_envs:
                raise ValueError(f"trigger was built for {trigger.num_envs} envs, controller for {num_envs}")
            if recovery is None:
                raise ValueError("a trigger rule needs a recovery to run when it fires")
        if recovery is not None and recovery.num_envs != num_envs:
            raise ValueError(f"recovery was built for {recovery.num_envs} envs, controller for {num_envs}")
        if skew and not (trigger is not None and trigger.detects_failures):
            raise ValueError(
                "skewing needs a trigger that detects failures (ProgressMonitor): only they are remembered"
            )
        self.num_envs = num_envs
        self.trigger, self.recovery, self.skew = trigger, recovery, skew
        self.max_recoveries = max_recoveries
        self.stride_phase = stride_phase
        self.memory = AvoidanceMemory(num_envs, avoid_dim, capacity=max(1, min(max_recoveries or 8, 32)))
        self.recoveries = torch.zeros(num_envs, dtype=torch.long)
        self.trigger_steps: list[list[int]] = [[] for _ in range(num_envs)]
        self._step = torch.zeros(num_envs, dtype=torch.long)
        self._clock = 0  # control steps since construction, shared by all envs (the aligned stride's phase)

    @classmethod
    def from_mode(
        cls,
        mode: Mode,
        num_envs: int,
        *,
        avoid_dim: int,
        recovery: Recovery | None,
        monitor: MonitorOptions | None = None,
        expected_progress_per_step=None,
        num_bins: int | None = None,
        interval_steps: int | None = None,
    ) -> BGRController:
        """The four methods of the paper's comparison, through one code path (``monitor``: the progress test's
        options, default :class:`MonitorOptions`; its rate: ``expected_progress_per_step``, else the options')."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        monitor = monitor or MonitorOptions()
        monitor.validate()
        trigger: Trigger | None = None
        if mode == "interval":
            if interval_steps is None:
                raise ValueError("mode 'interval' needs interval_steps")
            trigger = IntervalRecovery(interval_steps, num_envs)
        elif mode in ("bgr", "bgr_no_skew"):
            rate = expected_progress_per_step
            if rate is None:
                rate = monitor.expected_progress_per_step
            if rate is None:
                raise ValueError(f"mode {mode!r} needs expected_progress_per_step")
            trigger = ProgressMonitor.from_options(monitor, num_envs, rate, num_bins)
        return cls(
            num_envs,
            trigger=trigger,
            recovery=recovery if trigger is not None else None,
            avoid_dim=avoid_dim,
            skew=mode == "bgr",
            max_recoveries=monitor.max_recoveries,
            stride_phase=monitor.stride_phase,
        )

    @property
    def needs_values(self) -> bool:
        """Whether :meth:`observe` reads value distributions (so the value head must run)."""
        return self.trigger is not None and self.trigger.needs_values

    @property
    def values_due(self) -> Tensor:
        """``[num_envs]`` bool: whose value distribution :meth:`observe` reads at the coming step.

        All envs every step, unless the monitor scores every ``stride``-th step only. Then ``stride_phase``
        says which: ``"staggered"`` — env ``i`` at its steps ``t`` with ``(t + i) % stride == 0``, so a
        vectorised rollout scores about ``num_envs / stride`` envs per step (the value head's cost is spread
        evenly: the lowest per-step peak); ``"aligned"`` — every env on the same steps (every ``stride``-th
        call of :meth:`observe` since construction), so the head runs one batched pass over all envs every
        ``stride`` steps (the lowest mean where a batch of ``num_envs`` costs less than ``num_envs`` batches of
        one, as on a GPU or with a CNN head on a CPU).
        """
        if not self.needs_values:
            return torch.zeros(self.num_envs, dtype=torch.bool)
        stride = self.trigger.stride
        if stride == 1:
            return torch.ones(self.num_envs, dtype=torch.bool)
        if self.stride_phase == "aligned":
            return torch.full((self.num_envs,), self._clock % stride == 0)
        return (self._step + torch.arange(self.num_envs)) % stride == 0

    @property
    def recovering(self) -> Tensor:
        if self.recovery is None:
            return torch.zeros(self.num_envs, dtype=torch.bool)
        return self.recovery.active

    def reset(self, env_ids=None) -> None:
        """A new episode for the listed envs: empty avoidance sets, counters, history and recoveries."""
        ids = env_index(env_ids, self.num_envs, self.recoveries.device)
        if self.trigger is not None:
            self.trigger.reset(ids)
        if self.recovery is not None:
            self.recovery.cancel(ids)
        self.memory.reset(ids)
        self.recoveries[ids] = 0
        self._step[ids] = 0
        for i in ids.tolist():
            self.trigger_steps[i] = []

    def observe(
        self,
        value_probs: Tensor | None,
        avoid_points: Tensor,
        state: Tensor,
        last_action: Tensor | None = None,
        *,
        remember: Tensor | None = None,
        judge: Tensor | None = None,
    ) -> Tensor:
        """Lines 6-10 for one control step of every env; returns ``[num_envs]`` bool, triggered now.

        Envs that are recovering, out of recovery budget or not due a value (:attr:`values_due`) are not
        judged; only the judged envs' rows of ``value_probs`` are read. On a trigger the env's avoidance point
        is stored (full BGR only) and its recovery is started from its rows of the observed ``state`` and the
        ``last_action`` executed. ``remember`` (``[num_envs]`` bool, beyond the paper) says whose failure point
        may enter the avoidance set if it triggers now (None: every trigger's, the paper's Algorithm 1); a
        trigger that is not remembered still recovers and counts. ``judge`` (``[num_envs]`` bool, beyond the
        paper) says which envs may trigger now (None: all, the paper); the monitor still reads the others' values.
        """
        triggered = torch.zeros(self.num_envs, dtype=torch.bool)
        if self.trigger is not None:
            judged = ~self.recovering & self.values_due if self.needs_values else ~self.recovering
            if self.max_recoveries is not None:
                judged &= self.recoveries < self.max_recoveries
            if self.needs_values and value_probs is None:
                if judged.any():
                    raise ValueError("this controller's trigger reads values: value_probs is required")
                self.trigger.idle()
            else:
                triggered = self.trigger.update(value_probs, active=judged, judge=judge).cpu()
            ids = triggered.nonzero().flatten()
            if ids.numel():
                kept = ids if remember is None else ids[torch.as_tensor(remember).cpu()[ids]]
                if self.skew and kept.numel():
                    self.memory.add(kept, torch.as_tensor(avoid_points)[kept])
                state = torch.as_tensor(state)
                self.recovery.start(ids, state[ids], None if last_action is None else last_action[ids])
                self.recoveries[ids] += 1
                for i in ids.tolist():
                    self.trigger_steps[i].append(int(self._step[i]))
        self._step += 1
        self._clock += 1
        return triggered

    def has_failures(self, env_ids) -> Tensor:
        """``[n]`` bool: which listed envs skew now (full BGR, with a remembered failure): they draw N chunks."""
        ids = env_index(env_ids, self.num_envs, self.recoveries.device)
        if not self.skew:
            return torch.zeros(ids.numel(), dtype=torch.bool)
        return self.memory.counts[ids] > 0

    def choose(self, env_ids, candidates: Tensor, min_distance: float | None = None) -> tuple[Tensor, Tensor]:
        """Line 4 for the listed envs: ``candidates[n, N, H, avoid_dim]`` -> (index[n], clearance[n]);
        ``min_distance``: see :func:`~lerobot_bgr.skew.skew_select_batched` (None: the paper's Eq. skew)."""
        ids = env_index(env_ids, self.num_envs, self.recoveries.device)
        if candidates.shape[0] != ids.numel():
            raise ValueError(f"candidates hold {candidates.shape[0]} envs, {ids.numel()} env ids given")
        points, mask = self.memory.points[ids], self.memory.mask[ids]
        return skew_select_batched(candidates, points.to(candidates), mask.to(candidates.device), min_distance)

    def records(
        self,
        chosen: Tensor | None = None,
        clearance: Tensor | None = None,
        triggered=None,
        recovery_outcomes: list[str] | None = None,
        recovering: Tensor | None = None,
        positions: Tensor | None = None,
        grasped: Tensor | None = None,
        lag: Tensor | None = None,
    ) -> list[StepRecord]:
        """Telemetry for the step just observed, one record per env (see :class:`StepRecord`).

        ``recovering`` says which envs executed a recovery action this step (default: those still recovering
        now); ``positions`` ``[num_envs, P]`` are the observed positions the step was judged by; ``grasped``
        ``[num_envs]`` whether each env's current attempt had commanded a grasp before this step, ``lag`` its
        largest command-to-position gap so far (:attr:`StepRecord.attempt_lag`)."""
        recovering = self.recovering if recovering is None else recovering
        nan = torch.full((self.num_envs,), float("nan"))
        value, bound, threshold = self.trigger.readings() if self.trigger is not None else (nan, nan, nan)
        out = []
        for i in range(self.num_envs):
            out.append(
                StepRecord(
                    env_index=i,
                    step=int(self._step[i]) - 1,
                    value_mean=float(value[i]),
                    delta_upper_bound=float(bound[i]),
                    threshold=float(threshold[i]),
                    triggered=bool(triggered[i]) if triggered is not None else False,
                    recovering=bool(recovering[i]),
                    chosen_candidate=int(chosen[i]) if chosen is not None and chosen[i] >= 0 else -1,
                    min_distance=float(clearance[i]) if clearance is not None else float("nan"),
                    num_avoid=int(self.memory.counts[i]),
                    recovery_outcome=recovery_outcomes[i] if recovery_outcomes is not None else "",
                    position=tuple(float(x) for x in positions[i]) if positions is not None else (),
                    grasped=bool(grasped[i]) if grasped is not None else False,
                    attempt_lag=float(lag[i]) if lag is not None else 0.0,
                )
            )
        return out
