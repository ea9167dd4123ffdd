"""Categorical task progress and the statistics BGR reads off it.

Bin convention (the single source of truth for the whole project)
-----------------------------------------------------------------
Progress ``x`` is a number in ``[0, 1]`` (``t / T`` within an expert demo). With ``B`` bins,

* bin ``i`` covers progress ``[i / B, (i + 1) / B)``; the last bin also holds ``x = 1``;
* the training label of progress ``x`` is ``min(floor(x * B), B - 1)`` (:func:`progress_to_bin`);
* a bin's representative progress is its centre ``(i + 0.5) / B`` (:func:`bin_centers`);
* a difference of ``d`` bins is a progress difference of ``d / B``.

The paper (appendix "Value Function") uses ``B = 50`` bins of 2 % each. Differences of bins do not depend on
which point inside a bin represents it, so the trigger rule is the same whatever representative one picks.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

DEFAULT_NUM_BINS = 50
SUM_TOLERANCE = 1e-3


def validate_distribution(p: Tensor, name: str = "p") -> None:
    """Raise ``ValueError`` unless ``p`` holds categorical distributions over its last dim."""
    if not isinstance(p, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(p).__name__}")
    if p.ndim < 1 or p.shape[-1] < 2:
        raise ValueError(f"{name} must have at least 2 bins in its last dim, got shape {tuple(p.shape)}")
    if not torch.is_floating_point(p):
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {p.dtype}")
    if torch.isnan(p).any():
        raise ValueError(f"{name} contains NaN")
    if (p < 0).any():
        raise ValueError(f"{name} has negative probabilities (min {p.min().item():.3g})")
    sums = p.sum(dim=-1)
    worst = (sums - 1).abs().max().item() if sums.numel() else 0.0
    if worst > SUM_TOLERANCE:
        raise ValueError(f"{name} does not sum to 1 over its last dim (worst deviation {worst:.3g} > {SUM_TOLERANCE})")


def _validate_pair(p_now: Tensor, p_past: Tensor) -> None:
    validate_distribution(p_now, "p_now")
    validate_distribution(p_past, "p_past")
    if p_now.shape != p_past.shape:
        raise ValueError(
            f"p_now and p_past must have the same shape (same batch and bin count), "
            f"got {tuple(p_now.shape)} and {tuple(p_past.shape)}"
        )


def progress_to_bin(progress: Tensor, num_bins: int = DEFAULT_NUM_BINS) -> Tensor:
    """Training label of each progress value: ``min(floor(x * B), B - 1)``."""
    if num_bins < 2:
        raise ValueError(f"num_bins must be >= 2, got {num_bins}")
    if torch.isnan(progress).any():
        raise ValueError("progress contains NaN")
    if (progress < 0).any() or (progress > 1).any():
        raise ValueError(
            f"progress must lie in [0, 1], got range [{progress.min().item():.3g}, {progress.max().item():.3g}]"
        )
    return torch.clamp(torch.floor(progress * num_bins).long(), max=num_bins - 1)


def bin_centers(num_bins: int = DEFAULT_NUM_BINS, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
    """Representative progress of each bin: its centre ``(i + 0.5) / B``."""
    return (torch.arange(num_bins, dtype=dtype, device=device) + 0.5) / num_bins


def expected_progress(p: Tensor) -> Tensor:
    """Mean progress of categorical distributions ``p[..., B]`` (bin centres as representatives)."""
    validate_distribution(p)
    return p @ bin_centers(p.shape[-1], p.dtype, p.device)


def delta_distribution(p_now: Tensor, p_past: Tensor) -> Tensor:
    """Exact distribution of ``bin_now - bin_past`` for independent predictions.

    This is the paper's "convolution of the two distributions" (appendix "Implementing Progress Evaluation").
    Output index ``j`` holds the probability of a difference of ``j - (B - 1)`` bins, i.e. the support runs
    from ``-(B - 1)`` to ``B - 1``. Batched over all leading dims.
    """
    _validate_pair(p_now, p_past)
    num_bins = p_now.shape[-1]
    outer = p_now.unsqueeze(-1) * p_past.unsqueeze(-2)  # [..., i (now), j (past)]
    idx = torch.arange(num_bins, device=p_now.device)
    diff_index = (idx[:, None] - idx[None, :] + num_bins - 1).reshape(-1)
    flat = outer.reshape(*outer.shape[:-2], num_bins * num_bins)
    out = torch.zeros(*outer.shape[:-2], 2 * num_bins - 1, dtype=p_now.dtype, device=p_now.device)
    return out.index_add_(-1, diff_index, flat)


def delta_support(num_bins: int, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
    """Progress value of each index of :func:`delta_distribution`: ``d / B`` for ``d = -(B-1) .. B-1``."""
    return torch.arange(-(num_bins - 1), num_bins, dtype=dtype, device=device) / num_bins


def _moments(p: Tensor) -> tuple[Tensor, Tensor]:
    idx = torch.arange(p.shape[-1], dtype=p.dtype, device=p.device)
    mean = p @ idx
    var = p @ (idx * idx) - mean * mean
    return mean, var.clamp_min(0)


def progress_upper_bound(p_now: Tensor, p_past: Tensor, n_std: float = 2.0) -> Tensor:
    """Upper bound ``mean + n_std * std`` of the delta distribution, in progress units.

    The moments of a difference of independent variables are the difference of means and the sum of
    variances, so this equals the moments of :func:`delta_distribution` exactly without building it
    (the property tests check that identity).
    """
    _validate_pair(p_now, p_past)
    if not math.isfinite(n_std) or n_std < 0:
        raise ValueError(f"n_std must be a finite number >= 0, got {n_std}")
    return upper_bound_unchecked(p_now, p_past, n_std)


def upper_bound_unchecked(p_now: Tensor, p_past: Tensor, n_std: float) -> Tensor:
    """:func:`progress_upper_bound` without its checks, for inputs the caller has validated (the monitor and the
    calibration call it once per step or window)."""
    mean_now, var_now = _moments(p_now)
    mean_past, var_past = _moments(p_past)
    num_bins = p_now.shape[-1]
    return ((mean_now - mean_past) + n_std * torch.sqrt(var_now + var_past)) / num_bins


def soft_bin_targets(progress: Tensor, num_bins: int = DEFAULT_NUM_BINS) -> Tensor:
    """The paper's soft target: 1/3 on bins ``b - 1, b, b + 1``, renormalised where a neighbour is missing.

    At the first and last bin only two bins exist, so each gets 1/2.
    """
    b = progress_to_bin(progress, num_bins)
    out = torch.zeros(*b.shape, num_bins, dtype=torch.float32, device=progress.device)
    for offset in (-1, 0, 1):
        nb = b + offset
        valid = (nb >= 0) & (nb < num_bins)
        out.scatter_add_(-1, nb.clamp(0, num_bins - 1).unsqueeze(-1), valid.unsqueeze(-1).float())
    return out / out.sum(dim=-1, keepdim=True)


def kstep_bellman_target(
    v_now: Tensor,
    k: int,
    *,
    gamma: float = 1.0,
    r_minus: float = -1.0,
    r_plus: float = 0.0,
    now_is_success: Tensor | None = None,
) -> Tensor:
    """k-step Bellman target of ``V(s_{t-k})``: ``gamma^k V(s_t) + sum_{m<k} gamma^m r_minus``.

    Algorithm 1, line 6, with the constant non-success reward ``r_minus``; where ``s_t`` is a success state
    its value is the success reward ``r_plus`` (Section 3.2). BGR flags the strategy as suboptimal iff
    ``V(s_{t-k}) > target`` (:func:`bellman_suboptimal`). With ``gamma = 1``, ``r_minus = -1`` and values that
    count negative steps-to-go, ``V = -T (1 - progress)``, this is the progress rule
    ``progress_t - progress_{t-k} < k / T`` that :class:`~lerobot_bgr.monitor.ProgressMonitor` applies.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if not 0 < gamma <= 1:
        raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
    if torch.isnan(v_now).any():
        raise ValueError("v_now contains NaN")
    if now_is_success is not None:
        v_now = torch.where(now_is_success, torch.as_tensor(r_plus, dtype=v_now.dtype), v_now)
    reward_sum = k * r_minus if gamma == 1 else r_minus * (1 - gamma**k) / (1 - gamma)
    return gamma**k * v_now + reward_sum


def bellman_suboptimal(v_past: Tensor, v_now: Tensor, k: int, **kwargs) -> Tensor:
    """Algorithm 1, line 7: ``V(s_{t-k}) > y`` with ``y`` from :func:`kstep_bellman_target`."""
    if torch.isnan(v_past).any():
        raise ValueError("v_past contains NaN")
    return v_past > kstep_bellman_target(v_now, k, **kwargs)
