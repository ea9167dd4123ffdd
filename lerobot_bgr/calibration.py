"""Calibrating the progress threshold to the base policy's own pace (a departure from the paper).

The paper compares the upper bound of ``V(s_t) - V(s_{t-k})`` with the progress an *expert* makes in ``k``
steps (``progress_ratio = 1``). That presumes the base policy moves at the experts' pace in every window of
``k`` steps. A base trained on a small budget often does not: in a per-step dump of one CaddyGrasp-train episode our
CPU-trained base hovered about 10 steps at the grasp pose and lifted at about 60 % of the experts' rate (as the
value head reads it), so the rule fired on attempts that went on to succeed.

This module picks ``progress_ratio`` from value traces of *successful* base-policy rollouts on the training
distribution: the largest ratio (at most the paper's 1) under which the monitor would have let all but a
``quantile`` fraction of them finish, times a ``margin``. A real stall (no progress, or lost progress) has an
upper bound of about ``n_std`` standard deviations, below a calibrated threshold (failed CaddyGrasp attempts:
minima 0.035-0.066 against 0.146); a slow but working attempt stays above it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_bgr.monitor import ProgressMonitor
from lerobot_bgr.progress import upper_bound_unchecked, validate_distribution
from lerobot_bgr.rules import DEFAULT_FALSE_TRIGGER_RATE  # noqa: F401  (re-exported: the calibration's default alpha)


def min_progress_ratio(
    probs: Tensor, k: int, n_std: float, expected_progress_per_step: float, judged: Tensor | None = None
) -> float:
    """Smallest ``upper_bound(p_t, p_{t-k}) / (k * rate)`` over one rollout's value distributions ``[T, B]``.

    A :class:`~lerobot_bgr.monitor.ProgressMonitor` with ``progress_ratio`` ``r`` triggers on this rollout
    (before its last step) iff ``r`` exceeds this number. ``inf`` when the rollout is shorter than ``k + 1``.
    ``judged`` (bool ``[T]``, default all) names the steps the monitor may trigger at (``--policy.judge``,
    :func:`lerobot_bgr.step_loop.judge_mask`): only they count, as the monitor still reads every value.
    """
    if not isinstance(probs, Tensor) or probs.ndim != 2:
        raise ValueError(f"probs must be a [T, num_bins] tensor, got {getattr(probs, 'shape', type(probs))}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if not 0 < expected_progress_per_step <= 1:
        raise ValueError(f"expected_progress_per_step must lie in (0, 1], got {expected_progress_per_step}")
    validate_distribution(probs, "probs")
    if judged is not None:
        judged = torch.as_tensor(judged, dtype=torch.bool)
        if judged.shape != probs.shape[:1]:
            raise ValueError(f"judged must hold one flag per step ({probs.shape[0]}), got {tuple(judged.shape)}")
    if probs.shape[0] <= k:
        return math.inf
    ub = upper_bound_unchecked(probs[k:].double(), probs[:-k].double(), n_std)
    if judged is not None:
        ub = ub[judged[k:]]
        if ub.numel() == 0:
            return math.inf
    return float(ub.min()) / (k * expected_progress_per_step)


def rollout_scores(
    traces: Sequence[Tensor], k: int, n_std: float, rate: float, judged: Sequence[Tensor | None] | None = None
) -> list[float]:
    """:func:`min_progress_ratio` of each rollout, restricted by its mask in ``judged`` (None: every step)."""
    if judged is not None and len(judged) != len(traces):
        raise ValueError(f"judged holds {len(judged)} masks for {len(traces)} rollouts")
    masks = judged if judged is not None else [None] * len(traces)
    return [min_progress_ratio(p, k, n_std, rate, m) for p, m in zip(traces, masks, strict=True)]


def first_trigger(
    probs: Tensor,
    monitor: dict,
    *,
    stride: int = 1,
    start: int = 0,
    phase: int = 0,
    judged: Tensor | None = None,
) -> int | None:
    """The first step ``>= start`` at which a :class:`~lerobot_bgr.monitor.ProgressMonitor` (``monitor``: its
    keyword arguments) scoring steps ``phase, phase + stride, ...`` of a recorded rollout ``[T, B]`` triggers;
    None if it never does. Earlier triggers are not acted on (the replay does not cut the rollout there), so
    ``start`` = a failure's onset gives the delay with which that failure would be caught. ``judged`` (bool
    ``[T]``, default all) names the steps a ``--policy.judge`` rule lets the monitor trigger at."""
    if judged is not None:
        judged = torch.as_tensor(judged, dtype=torch.bool)
        if judged.shape != probs.shape[:1]:
            raise ValueError(f"judged must hold one flag per step ({probs.shape[0]}), got {tuple(judged.shape)}")
    m = ProgressMonitor(**(monitor | {"stride": stride}))
    for t in range(phase, len(probs), stride):
        judge = None if judged is None else judged[t][None]
        if m.update(probs[t][None].double(), judge=judge)[0] and t >= start:
            return t
    return None


@dataclass(frozen=True)
class Calibration:
    """The chosen ratio and what it was chosen from (for the results file)."""

    progress_ratio: float
    per_rollout_min_ratio: list[float]  # one per successful rollout, in the order given
    quantile: float
    margin: float
    # conformal rule only: the stated bound on the chance that a new successful rollout is cut
    target_false_trigger_rate: float | None = None
    # training-conditional rule only: the chance that the stated rate holds for this calibration (None: marginal)
    confidence: float | None = None

    @property
    def n_used(self) -> int:
        """Rollouts that set the ratio: those that never lost progress with confidence and ran past ``k``."""
        return sum(0 < m < math.inf for m in self.per_rollout_min_ratio)

    def to_dict(self) -> dict:
        return {
            "progress_ratio": self.progress_ratio,
            "n_rollouts": len(self.per_rollout_min_ratio),
            "n_used": self.n_used,
            "per_rollout_min_ratio": self.per_rollout_min_ratio,
            "quantile": self.quantile,
            "margin": self.margin,
            "target_false_trigger_rate": self.target_false_trigger_rate,
            "confidence": self.confidence,
        }


def calibrate_progress_ratio(
    successful_traces: Sequence[Tensor],
    *,
    k: int,
    n_std: float,
    expected_progress_per_step: float,
    quantile: float = 0.0,
    margin: float = 0.9,
    judged: Sequence[Tensor] | None = None,
) -> Calibration:
    """``progress_ratio`` that spares the successful rollouts: ``min(1, margin * q-quantile of their minima)``.

    ``successful_traces`` are value distributions ``[T, B]`` of base-policy rollouts that succeeded, each cut
    at its success. With ``quantile = 0`` none of the rollouts that never lost progress would have triggered
    (the slowest one sets the ratio). Rollouts that did lose progress are kept in the record, not used.
    ``judged``, one mask per rollout, restricts each to the steps the monitor may trigger at
    (:func:`min_progress_ratio`).
    """
    if not successful_traces:
        raise ValueError("no successful rollouts to calibrate on: keep the paper's progress_ratio = 1")
    minima = rollout_scores(successful_traces, k, n_std, expected_progress_per_step, judged)
    return quantile_ratio_from_scores(minima, quantile=quantile, margin=margin)


def quantile_ratio_from_scores(minima: Sequence[float], *, quantile: float = 0.0, margin: float = 0.9) -> Calibration:
    """:func:`calibrate_progress_ratio` from the successful rollouts' scores (:func:`min_progress_ratio`), however
    they were obtained (value traces, or a shadow run's logged upper bounds)."""
    if not minima:
        raise ValueError("no successful rollouts to calibrate on: keep the paper's progress_ratio = 1")
    if not 0 <= quantile < 1:
        raise ValueError(f"quantile must lie in [0, 1), got {quantile}")
    if not 0 < margin <= 1:
        raise ValueError(f"margin must lie in (0, 1], got {margin}")
    minima = [float(m) for m in minima]
    # a rollout that lost progress with confidence (minimum <= 0) triggers at any ratio: it made a mistake it
    # recovered from by itself, and says nothing about how slow a working attempt may be
    usable = torch.tensor([m for m in minima if 0 < m < math.inf], dtype=torch.float64)
    if usable.numel() == 0:
        if any(m == math.inf for m in minima):
            return Calibration(1.0, minima, quantile, margin)  # all successes came within k steps
        raise ValueError(
            "every successful rollout lost progress with confidence at some step: no ratio would spare them; "
            "check the value head (lerobot-bgr value-report) or keep the paper's progress_ratio = 1"
        )
    # "lower" picks an observed minimum, so the spared fraction is exact on the rollouts given
    ratio = min(1.0, margin * float(torch.quantile(usable, quantile, interpolation="lower")))
    return Calibration(ratio, minima, quantile, margin)


def conformal_rank(n: int, alpha: float, confidence: float | None = None) -> int:
    """Which smallest of ``n`` exchangeable scores to threshold at so that a new one falls below it with chance at
    most ``alpha`` (0: none works).

    ``confidence`` None: the marginal split-conformal rank ``floor(alpha (n + 1))`` (the bound holds on average
    over calibration sets). A number: the training-conditional (PAC) rank, the largest ``j`` whose threshold's
    miss rate exceeds ``alpha`` with probability at most ``1 - confidence`` over calibration sets. The miss rate
    of the ``j``-th smallest of ``n`` continuous scores is Beta(j, n + 1 - j)-distributed, and
    ``P(Beta(j, n + 1 - j) > alpha) = P(Binomial(n, alpha) < j)``, so ``j`` is the largest with
    ``P(Binomial(n, alpha) <= j - 1) <= 1 - confidence`` (Vovk 2012, "Conditional validity of inductive
    conformal predictors")."""
    if not 0 < alpha < 1:
        raise ValueError(f"target_false_trigger_rate must lie in (0, 1), got {alpha}")
    if confidence is None:
        return math.floor(alpha * (n + 1))
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    cdf, j = 0.0, 0
    for i in range(n):  # cdf = P(Binomial(n, alpha) <= i)
        cdf += math.comb(n, i) * alpha**i * (1 - alpha) ** (n - i)
        if cdf > 1 - confidence:
            break
        j = i + 1
    return j


def conformal_progress_ratio(
    successful_traces: Sequence[Tensor],
    *,
    k: int,
    n_std: float,
    expected_progress_per_step: float,
    target_false_trigger_rate: float,
    margin: float = 1.0,
    judged: Sequence[Tensor] | None = None,
    confidence: float | None = None,
) -> Calibration:
    """``progress_ratio`` with a stated bound on cutting a successful attempt (split-conformal, beyond the paper).

    Each successful rollout's score is :func:`min_progress_ratio`: the monitor cuts it iff ``progress_ratio``
    exceeds its score. With ``n`` scores and ``alpha = target_false_trigger_rate``, the ratio is the
    ``j``-th smallest score, ``j = floor(alpha (n + 1))`` (times ``margin <= 1``, capped at the paper's 1).

    Guarantee: if a new successful rollout's score is exchangeable with the ``n`` given (the same base policy,
    value head, monitor settings and start-state distribution, rollouts drawn independently), the chance that
    the monitor cuts it is at most ``j / (n + 1) <= alpha``. It is a marginal bound over start states, for an
    attempt judged from its start (a retry after a recovery starts elsewhere and is not covered), and it says
    nothing about how fast failures are caught. Rollouts that lost progress with confidence (score <= 0) count:
    the monitor would cut them at any ratio, and leaving them out would break the bound. Needs
    ``n >= 1 / alpha - 1`` scores; fewer cannot bound the rate. With ``judged`` (one mask per rollout, the
    steps the monitor may trigger at under a ``judge`` rule) the scores, and so the bound, are those of that
    rule; the masks come from the same rollouts, so exchangeability is unchanged. ``confidence`` (e.g. 0.9) asks
    for the training-conditional bound instead (:func:`conformal_rank`): the rate holds with that probability for
    *this* calibration, not only on average over calibrations; it needs more rollouts for the same rate.
    """
    if not successful_traces:
        raise ValueError("no successful rollouts to calibrate on: keep the paper's progress_ratio = 1")
    minima = rollout_scores(successful_traces, k, n_std, expected_progress_per_step, judged)
    return conformal_ratio_from_scores(
        minima, target_false_trigger_rate=target_false_trigger_rate, margin=margin, confidence=confidence
    )


def conformal_ratio_from_scores(
    minima: Sequence[float], *, target_false_trigger_rate: float, margin: float = 1.0, confidence: float | None = None
) -> Calibration:
    """:func:`conformal_progress_ratio` from the successful rollouts' scores (:func:`min_progress_ratio`),
    however they were obtained (value traces, or a shadow run's logged upper bounds); the same guarantee."""
    if not 0 < target_false_trigger_rate < 1:
        raise ValueError(f"target_false_trigger_rate must lie in (0, 1), got {target_false_trigger_rate}")
    if not 0 < margin <= 1:
        raise ValueError(f"margin must lie in (0, 1], got {margin}")
    if not minima:
        raise ValueError("no successful rollouts to calibrate on: keep the paper's progress_ratio = 1")
    minima = [float(m) for m in minima]
    n = len(minima)
    j = conformal_rank(n, target_false_trigger_rate, confidence)
    if j < 1:
        need = (
            math.ceil(1 / target_false_trigger_rate - 1)
            if confidence is None
            else next(
                m for m in range(n + 1, 100 * n + 1000) if conformal_rank(m, target_false_trigger_rate, confidence) >= 1
            )
        )
        raise ValueError(
            f"{n} successful rollouts cannot bound the false-trigger rate at {target_false_trigger_rate}"
            f"{'' if confidence is None else f' with confidence {confidence}'}: it needs at least {need}"
        )
    score = sorted(minima)[j - 1]
    if score <= 0:
        raise ValueError(
            f"{sum(m <= 0 for m in minima)} of {n} successful rollouts lost progress with confidence (score <= 0: "
            f"cut at any ratio), and a rate of {target_false_trigger_rate} allows {j - 1}: no ratio keeps the "
            f"false-trigger rate under it; check the value head (lerobot-bgr value-report)"
        )
    ratio = min(1.0, margin * score)
    return Calibration(ratio, minima, j / (n + 1), margin, target_false_trigger_rate, confidence)
