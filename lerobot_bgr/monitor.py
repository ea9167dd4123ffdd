"""Trigger rules of Algorithm 1: the k-step progress test of Section 3.3, and the interval baseline.

Both triggers share one interface (:class:`Trigger`), so the controller never asks which one it holds.
:class:`MonitorOptions` is the progress test's settings, checked in one place (:meth:`MonitorOptions.validate`)
for the core and for ``BGRConfig``'s flat ``--policy.k`` / ``--policy.n_std`` / ... flags, whose names its
messages use. :data:`JUDGE_RULES` says where an attempt may be judged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import torch
from torch import Tensor

from lerobot_bgr.batch import env_index
from lerobot_bgr.progress import bin_centers, upper_bound_unchecked, validate_distribution
from lerobot_bgr.rules import JUDGE_RULES, check_rule

STRIDE_PHASES: tuple[str, ...] = ("staggered", "aligned")  # which envs a strided monitor scores at a step


def judge_mask(rule: str, grasped: Tensor, lag: Tensor, obstruction_lag: float | None) -> Tensor | None:
    """Where the progress test may trigger under ``judge=rule``; None for the paper's ``always``."""
    return check_rule(JUDGE_RULES, rule, "--policy.judge", obstruction_lag=obstruction_lag).mask(
        grasped, lag, obstruction_lag
    )


@dataclass
class MonitorOptions:
    """The progress test's settings (``BGRConfig`` sets them with its flat flags; :meth:`flag` names them)."""

    k: int = 20  # steps between the two values compared (the paper: 20)
    n_std: float = 2.0  # the upper bound is mean + n_std std of the delta distribution (the paper: 2)
    progress_ratio: float = 1.0  # scales the expected progress; the paper uses 1
    expected_progress_per_step: float | None = None  # None: the value head's 1 / mean demo length
    stride: int = 1  # score an env every stride-th step (1: every step, the paper); must divide k
    stride_phase: str = "staggered"  # which envs a stride > 1 scores at a step (STRIDE_PHASES)
    judge: str = "always"  # where an attempt may trigger (JUDGE_RULES)
    max_recoveries: int | None = 20  # past this many recoveries in an episode the test is off (the paper: 20)
    # beyond the paper: no trigger where the value k steps ago left less headroom below the top bin than the
    # progress expected over k steps (a head at its top cannot rise by it: the end of a good attempt is no shortfall)
    skip_near_done: bool = False

    # BGRConfig's flag of each field where it is not --policy.<field>
    FLAGS = {"stride": "value_stride", "stride_phase": "value_stride_phase"}

    @classmethod
    def flag(cls, name: str) -> str:
        return f"--policy.{cls.FLAGS.get(name, name)}"

    def validate(self, *, has_gripper: bool | None = None, obstruction_lag=...) -> None:
        """Each field's own check, and the judge rule against the robot where that is known."""
        f = self.flag
        if not isinstance(self.k, int) or self.k < 1:
            raise ValueError(f"{f('k')} must be >= 1 (an integer), got {self.k!r}")
        if not isinstance(self.stride, int) or self.stride < 1 or self.k % self.stride:
            raise ValueError(f"{f('stride')} must be >= 1 and divide {f('k')}={self.k}, got {self.stride!r}")
        if self.stride_phase not in STRIDE_PHASES:
            raise ValueError(
                f"{f('stride_phase')} must be one of {', '.join(STRIDE_PHASES)}, got {self.stride_phase!r}"
            )
        if not (math.isfinite(self.n_std) and self.n_std >= 0):
            raise ValueError(f"{f('n_std')} must be a finite number >= 0, got {self.n_std}")
        if not (math.isfinite(self.progress_ratio) and self.progress_ratio > 0):
            raise ValueError(f"{f('progress_ratio')} must be a finite number > 0, got {self.progress_ratio}")
        rate = self.expected_progress_per_step
        if rate is not None and not 0 < rate <= 1:
            raise ValueError(f"{f('expected_progress_per_step')} must lie in (0, 1], got {rate}")
        if self.max_recoveries is not None and self.max_recoveries < 0:
            raise ValueError(f"{f('max_recoveries')} must be >= 0, got {self.max_recoveries}")
        check_rule(JUDGE_RULES, self.judge, f("judge"), has_gripper=has_gripper, obstruction_lag=obstruction_lag)


class Trigger(Protocol):
    """What the controller asks of a trigger rule (:class:`ProgressMonitor`, :class:`IntervalRecovery`)."""

    num_envs: int
    stride: int  # the caller scores an env every stride-th step

    @property
    def needs_values(self) -> bool: ...  # update() reads value distributions

    @property
    def detects_failures(self) -> bool: ...  # a trigger means the attempt failed (so skew may remember it)

    def update(self, p: Tensor | None, active: Tensor | None = None, judge: Tensor | None = None) -> Tensor: ...

    def idle(self) -> None: ...

    def reset(self, env_ids=None) -> None: ...

    def readings(self) -> tuple[Tensor, Tensor, Tensor]: ...  # value mean, upper bound, threshold per env


class ProgressMonitor:
    """Flags a strategy as failing when the value head is confident progress fell short.

    Per env it keeps the value distributions of the current attempt in a ring buffer of ``k + 1`` entries.
    Once it holds the distribution from ``k`` steps ago, it triggers iff

        ``progress_upper_bound(p_t, p_{t-k}, n_std) < progress_ratio * k * expected_progress_per_step``

    i.e. even the optimistic end (mean + n_std std) of the delta distribution stays below the progress an
    expert makes in ``k`` steps (the paper's Eq. progress with gamma = 1, r = -1; appendix "Implementing
    Progress Evaluation": k = 20, n_std = 2). After a trigger that env's history restarts: the next attempt
    is judged only on its own states.

    ``expected_progress_per_step`` is a float or a tensor of one value per env (e.g. per-task demo length).
    ``progress_ratio`` scales the threshold; the paper uses 1.

    ``stride`` (beyond the paper, default 1 = the paper): the caller scores an env only every ``stride``-th
    step (e.g. to keep an image value head within the control rate) and calls :meth:`update` for it only
    then. The test still compares values ``k`` steps apart — the ring buffer holds ``k / stride + 1``
    updates, so ``k`` must be a multiple of ``stride`` — and the threshold is unchanged; a shortfall is
    seen up to ``stride - 1`` steps later.
    """

    def __init__(
        self,
        k: int = 20,
        n_std: float = 2.0,
        expected_progress_per_step: float | Tensor | None = None,
        num_envs: int = 1,
        progress_ratio: float = 1.0,
        num_bins: int | None = None,
        stride: int = 1,
        skip_near_done: bool = False,
    ) -> None:
        if expected_progress_per_step is None:
            raise ValueError(
                "expected_progress_per_step is required (e.g. 1 / mean demo length; a bgr_value head records it)"
            )
        MonitorOptions(k=k, n_std=n_std, progress_ratio=progress_ratio, stride=stride).validate()
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        rate = torch.as_tensor(expected_progress_per_step, dtype=torch.float64).flatten()
        if rate.numel() not in (1, num_envs):
            raise ValueError(
                f"expected_progress_per_step must be a scalar or hold one value per env ({num_envs}), "
                f"got {rate.numel()} values"
            )
        if torch.isnan(rate).any() or (rate <= 0).any() or (rate > 1).any():
            raise ValueError(f"expected_progress_per_step must lie in (0, 1], got {rate.tolist()}")
        self.k = k
        self.stride = stride
        self.span = k // stride  # updates between the two values the test compares
        self.n_std = float(n_std)
        self.num_envs = num_envs
        self.progress_ratio = float(progress_ratio)
        self.expected_progress_per_step = rate.expand(num_envs).clone()
        self.num_bins = num_bins
        self.skip_near_done = bool(skip_near_done)
        self._history: Tensor | None = None  # [num_envs, span + 1, B], allocated on first update
        self._count = torch.zeros(num_envs, dtype=torch.long)
        self.last_upper_bound = torch.full((num_envs,), float("nan"))
        self.last_value_mean = torch.full((num_envs,), float("nan"))

    @staticmethod
    def options_kwargs(options: MonitorOptions, expected_progress_per_step, num_bins: int | None = None) -> dict:
        """The constructor's keywords for ``options`` at the given rate: what a caller that replays the monitor
        (a calibration, a report) passes, so that every option reaches every replay."""
        return {
            "k": options.k,
            "n_std": options.n_std,
            "expected_progress_per_step": expected_progress_per_step,
            "progress_ratio": options.progress_ratio,
            "num_bins": num_bins,
            "stride": options.stride,
            "skip_near_done": options.skip_near_done,
        }

    @classmethod
    def from_options(
        cls, options: MonitorOptions, num_envs: int, expected_progress_per_step, num_bins: int | None = None
    ) -> ProgressMonitor:
        """The monitor ``options`` describe, at the given rate (a float or one per env)."""
        return cls(num_envs=num_envs, **cls.options_kwargs(options, expected_progress_per_step, num_bins))

    needs_values = True
    detects_failures = True

    def readings(self) -> tuple[Tensor, Tensor, Tensor]:
        """Per env: the last value mean, delta upper bound (NaN where not judged) and the threshold."""
        return self.last_value_mean, self.last_upper_bound, self.threshold

    @property
    def threshold(self) -> Tensor:
        """Progress expected over ``k`` steps, per env; a trigger needs the upper bound below it."""
        return (self.progress_ratio * self.k * self.expected_progress_per_step).float()

    @property
    def steps_in_attempt(self) -> Tensor:
        """How many distributions each env's current attempt holds."""
        return self._count.clone()

    def update(self, p: Tensor, active: Tensor | None = None, judge: Tensor | None = None) -> Tensor:
        """Push one value distribution per env; returns which envs triggered at this step.

        ``active`` (bool ``[num_envs]``) leaves the other envs untouched, e.g. those that are recovering.
        ``judge`` (bool ``[num_envs]``, default all) says which active envs may trigger; the others' values
        still enter their history, so the test stays ``k`` steps wide when judging resumes.
        """
        if not isinstance(p, Tensor) or p.ndim != 2:
            raise ValueError(f"p must be a [num_envs, num_bins] tensor, got {getattr(p, 'shape', type(p))}")
        if p.shape[0] != self.num_envs:
            raise ValueError(f"p holds {p.shape[0]} envs, the monitor was built for num_envs={self.num_envs}")
        if self.num_bins is not None and p.shape[1] != self.num_bins:
            raise ValueError(f"p has {p.shape[1]} bins, the monitor expects num_bins={self.num_bins}")
        if self._history is None or self._history.device != p.device or self._history.dtype != p.dtype:
            self._history = torch.zeros(self.num_envs, self.span + 1, p.shape[1], dtype=p.dtype, device=p.device)
            self._count = self._count.to(p.device)
            self.last_upper_bound = self.last_upper_bound.to(p.device)
            self.last_value_mean = self.last_value_mean.to(p.device)
        elif self._history.shape[-1] != p.shape[1]:
            raise ValueError(f"p has {p.shape[1]} bins, earlier updates had {self._history.shape[-1]}")
        if active is None:
            active = torch.ones(self.num_envs, dtype=torch.bool, device=p.device)
        else:
            active = torch.as_tensor(active, dtype=torch.bool, device=p.device)
            if active.shape != (self.num_envs,):
                raise ValueError(f"active must have shape ({self.num_envs},), got {tuple(active.shape)}")

        # envs not judged this step (e.g. recovering) report NaN rather than a stale reading
        self.last_upper_bound[~active] = float("nan")
        self.last_value_mean[~active] = float("nan")
        envs = active.nonzero().flatten()
        validate_distribution(p[envs], "p")  # rows of envs not judged now are not read (e.g. not scored)
        slots = self._count[envs] % (self.span + 1)
        self._history[envs, slots] = p[envs]
        self._count[envs] += 1
        centers = bin_centers(p.shape[1], p.dtype, p.device)
        self.last_value_mean[envs] = (p[envs] @ centers).to(self.last_value_mean.dtype)

        ready = active & (self._count > self.span)
        triggered = torch.zeros(self.num_envs, dtype=torch.bool, device=p.device)
        self.last_upper_bound[active] = float("nan")
        if ready.any():
            r = ready.nonzero().flatten()
            past = self._history[r, self._count[r] % (self.span + 1)]
            ub = upper_bound_unchecked(p[r], past, self.n_std)  # p was validated above; history holds validated rows
            self.last_upper_bound[r] = ub.to(self.last_upper_bound.dtype)
            threshold = self.threshold.to(p.device)[r].to(ub.dtype)
            fires = ub < threshold
            if self.skip_near_done:  # headroom below the top bin centre, as the value read k steps ago
                fires &= centers[-1] - past @ centers >= threshold
            triggered[r] = fires
            if judge is not None:
                triggered &= torch.as_tensor(judge, dtype=torch.bool, device=p.device)
        self._count[triggered] = 0
        return triggered

    def idle(self) -> None:
        """A step on which no env is scored (all recovering, or none due a value): telemetry reads NaN."""
        self.last_upper_bound[:] = float("nan")
        self.last_value_mean[:] = float("nan")

    def reset(self, env_ids=None) -> None:
        """Forget the history of the given envs (all when ``None``): a new episode or attempt begins."""
        ids = env_index(env_ids, self.num_envs, self._count.device)
        self._count[ids] = 0
        self.last_upper_bound[ids] = float("nan")
        self.last_value_mean[ids] = float("nan")


class IntervalRecovery:
    """The paper's interval-recovery baseline: trigger every ``interval`` steps of an attempt, per env.

    The paper tunes ``interval`` as the mean expert episode length plus a buffer (appendix "More Details on
    Ablations"). It reads no values, and its triggers are not failures (nothing is remembered for skew).
    """

    needs_values = False
    detects_failures = False
    stride = 1

    def __init__(self, interval: int, num_envs: int = 1) -> None:
        if not isinstance(interval, int) or interval < 1:
            raise ValueError(f"interval must be an integer >= 1, got {interval!r}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.interval, self.num_envs = interval, num_envs
        self._count = torch.zeros(num_envs, dtype=torch.long)
        self._nan = torch.full((num_envs,), float("nan"))

    @property
    def steps_in_attempt(self) -> Tensor:
        return self._count.clone()

    def update(self, p: Tensor | None = None, active: Tensor | None = None, judge: Tensor | None = None) -> Tensor:
        """Count one step for the active envs (``p`` is not read); ``judge`` says which may trigger now."""
        if active is None:
            active = torch.ones(self.num_envs, dtype=torch.bool)
        active = torch.as_tensor(active, dtype=torch.bool).cpu()
        if active.shape != (self.num_envs,):
            raise ValueError(f"active must have shape ({self.num_envs},), got {tuple(active.shape)}")
        self._count[active] += 1
        triggered = active & (self._count >= self.interval)
        if judge is not None:
            triggered &= torch.as_tensor(judge, dtype=torch.bool).cpu()
        self._count[triggered] = 0
        return triggered

    def idle(self) -> None:
        """Nothing to clear: the interval keeps no readings."""

    def readings(self) -> tuple[Tensor, Tensor, Tensor]:
        return self._nan, self._nan, self._nan

    def reset(self, env_ids=None) -> None:
        self._count[env_index(env_ids, self.num_envs, self._count.device)] = 0
