"""Strategy evaluation: the k-step progress test of Section 3.3, batched over envs."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from lerobot_bgr.progress import bin_centers, upper_bound_unchecked, validate_distribution


def env_index(env_ids, num_envs: int, device) -> Tensor:
    """``env_ids`` (None = all, a bool mask or indices) as checked indices into ``num_envs`` envs."""
    if env_ids is None:
        return torch.arange(num_envs, device=device)
    ids = torch.as_tensor(env_ids, device=device)
    if ids.dtype == torch.bool:
        if ids.shape != (num_envs,):
            raise ValueError(f"boolean env mask must have shape ({num_envs},), got {tuple(ids.shape)}")
        return ids.nonzero().flatten()
    ids = ids.long().flatten()
    if ids.numel() and (ids.min() < 0 or ids.max() >= num_envs):
        raise ValueError(f"env ids must lie in [0, {num_envs}), got {ids.tolist()}")
    return ids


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
    ) -> None:
        if expected_progress_per_step is None:
            raise ValueError(
                "expected_progress_per_step is required (e.g. 1 / mean demo length; a bgr_value head records it)"
            )
        if not isinstance(k, int) or k < 1:
            raise ValueError(f"k must be an integer >= 1, got {k!r}")
        if not isinstance(stride, int) or stride < 1 or k % stride:
            raise ValueError(f"stride must be an integer >= 1 that divides k={k}, got {stride!r}")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if not math.isfinite(n_std) or n_std < 0:
            raise ValueError(f"n_std must be a finite number >= 0, got {n_std}")
        if not math.isfinite(progress_ratio) or progress_ratio <= 0:
            raise ValueError(f"progress_ratio must be a finite number > 0, got {progress_ratio}")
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
        self._history: Tensor | None = None  # [num_envs, span + 1, B], allocated on first update
        self._count = torch.zeros(num_envs, dtype=torch.long)
        self.last_upper_bound = torch.full((num_envs,), float("nan"))
        self.last_value_mean = torch.full((num_envs,), float("nan"))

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
            triggered[r] = ub < self.threshold.to(p.device)[r].to(ub.dtype)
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
