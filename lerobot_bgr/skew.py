"""Non-parametric behaviour skewing (Section 3.4, Eq. skew): best-of-N away from remembered failures."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_bgr.rules import AVOID_RULES, check_rule


def _check_finite(x: Tensor, name: str) -> None:
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf")


def _end(points: Tensor) -> Tensor:
    if points.ndim < 2 or points.shape[-2] == 0:
        raise ValueError(f"points must be [..., H, D] with H >= 1, got shape {tuple(points.shape)}")
    return points[..., -1:, :]


def _heading(points: Tensor, heading_gain: float) -> Tensor:
    if not heading_gain >= 0:
        raise ValueError(f"heading_gain must be >= 0, got {heading_gain}")
    end = _end(points)
    return end + heading_gain * (end - points[..., :1, :])


# Which points of a candidate Eq. (skew) compares with the failure points: name -> (points [..., H, D], heading
# gain) -> the judged points [..., H', D] (see :func:`strategy_points`). A new rule is one entry and one test.
SKEW_POINTS: dict[str, Callable[[Tensor, float], Tensor]] = {
    "chunk": lambda points, gain: points,  # the paper: every point the chunk covers
    "end": lambda points, gain: _end(points),
    "heading": _heading,
}


def remember_mask(rule: str, grasped: Tensor, lag: Tensor, obstruction_lag: float | None) -> Tensor | None:
    """Which triggers enter the avoidance set under ``skew.avoid=rule``; None for the paper's ``all``."""
    return check_rule(AVOID_RULES, rule, "--policy.skew.avoid", obstruction_lag=obstruction_lag).mask(
        grasped, lag, obstruction_lag
    )


def strategy_points(points: Tensor, mode: str = "chunk", heading_gain: float = 1.0) -> Tensor:
    """The points of each candidate (``[..., H, D]`` -> ``[..., H', D]``) that Eq. (skew) judges.

    ``chunk`` (the paper): all ``H`` points the chunk covers. Beyond the paper, two ways of judging a candidate
    by where it is going rather than where it passes: ``end`` keeps only its last point (from home, every
    candidate starts alike, so the shared first points hide how the candidates differ); ``heading`` moves that
    last point on along the chunk's first-to-last displacement by ``heading_gain`` times its length, i.e. where
    the candidate leads if the motion goes on (``heading_gain=0`` is ``end``).
    """
    if mode not in SKEW_POINTS:
        raise ValueError(f"unknown skew points {mode!r}; expected one of {', '.join(SKEW_POINTS)}")
    return SKEW_POINTS[mode](points, heading_gain)


@dataclass
class SkewOptions:
    """How Eq. (skew) picks among the N candidates (``BGRConfig.skew``: flags ``--policy.skew.*``)."""

    # per position dim, distances are divided by this; None: 1 for end-effector kinds, and for joints the
    # range (max - min) of each joint over the base policy's training data (joints differ in reach)
    scale: tuple[float, ...] | None = None
    # which points of a candidate are compared with the failure points (SKEW_POINTS): "chunk" = all the executed
    # points (the paper's Eq. skew); beyond the paper, "end" = its last point only, "heading" = that point moved
    # on along the chunk's displacement by heading_gain times its length (where the candidate is going)
    points: str = "chunk"
    # "heading" only: how far past the chunk's end, in chunk lengths (0 is "end")
    heading_gain: float = 1.0
    # beyond the paper: None = Eq. (skew), the candidate farthest from the failures; a distance (in the scaled
    # units above, metres for end-effector kinds) = the first of the N i.i.d. candidates whose judged points all
    # stay that far from every failure point (a typical draw that avoids them), the farthest only if none does
    min_distance: float | None = None
    # beyond the paper: None = every chunk after a failure is skewed (Algorithm 1); k = only the first k chunks of
    # each attempt (after each recovery) draw N candidates, the rest of the attempt one, as the base would: the
    # strategy is picked where the attempt sets out, its execution left to the base (docs/decisions.md)
    first_chunks: int | None = None
    # which detected failures are remembered and avoided: "all" (the paper) or another rule of the table
    # lerobot_bgr.rules.AVOID_RULES, e.g. "before_grasp" (needs a gripper dim) or "obstructed" (needs
    # action_space.obstruction_lag): only failures that look like a failed strategy, the rest retried freely
    avoid: str = "all"

    def validate(self, *, has_gripper: bool | None = None, obstruction_lag=...) -> None:
        """Each field's own check, and the avoid rule against the robot where that is known."""
        if self.scale is not None and not all(s > 0 for s in self.scale):
            raise ValueError(f"--policy.skew.scale must hold numbers > 0, got {list(self.scale)}")
        if self.points not in SKEW_POINTS:
            raise ValueError(f"--policy.skew.points must be one of {', '.join(SKEW_POINTS)}, got {self.points!r}")
        if not self.heading_gain >= 0:
            raise ValueError(f"--policy.skew.heading_gain must be >= 0, got {self.heading_gain}")
        if self.min_distance is not None and not self.min_distance > 0:
            raise ValueError(f"--policy.skew.min_distance must be > 0, got {self.min_distance}")
        if self.first_chunks is not None and not self.first_chunks >= 1:
            raise ValueError(f"--policy.skew.first_chunks must be >= 1, got {self.first_chunks}")
        check_rule(
            AVOID_RULES, self.avoid, "--policy.skew.avoid", has_gripper=has_gripper, obstruction_lag=obstruction_lag
        )


def candidate_clearance(candidates: Tensor, avoid: Tensor, avoid_mask: Tensor | None = None) -> Tensor:
    """``min_{t, j} ||avoid_j - candidates[..., i, t, :]||^2`` for every candidate ``i``.

    ``candidates`` is ``[..., N, H, D]`` and ``avoid`` is ``[..., M, D]`` with the same leading dims.
    ``avoid_mask`` (``[..., M]``, bool) marks which avoidance rows are real; padded rows are ignored.
    Where an env has no avoidance point the clearance is ``inf``.
    """
    if candidates.ndim < 3:
        raise ValueError(f"candidates must be [..., N, H, D], got shape {tuple(candidates.shape)}")
    if avoid.ndim != candidates.ndim - 1:
        raise ValueError(
            f"avoid must be [..., M, D] with the candidates' leading dims, got {tuple(avoid.shape)} "
            f"for candidates {tuple(candidates.shape)}"
        )
    if avoid.shape[-1] != candidates.shape[-1]:
        raise ValueError(
            f"avoidance points have dim {avoid.shape[-1]}, candidate actions have dim {candidates.shape[-1]}"
        )
    if avoid.shape[:-2] != candidates.shape[:-3]:
        raise ValueError(f"leading dims differ: candidates {tuple(candidates.shape)}, avoid {tuple(avoid.shape)}")
    _check_finite(candidates, "candidates")
    # [..., N, H, 1, D] - [..., 1, 1, M, D] -> [..., N, H, M]
    sq = (candidates.unsqueeze(-2) - avoid.unsqueeze(-3).unsqueeze(-3)).pow(2).sum(-1)
    if avoid_mask is not None:
        if avoid_mask.shape != avoid.shape[:-1]:
            raise ValueError(f"avoid_mask must have shape {tuple(avoid.shape[:-1])}, got {tuple(avoid_mask.shape)}")
        sq = sq.masked_fill(~avoid_mask.unsqueeze(-2).unsqueeze(-2), float("inf"))
        _check_finite(avoid[avoid_mask], "avoid")
    else:
        _check_finite(avoid, "avoid")
    if sq.shape[-1] == 0:
        return torch.full(sq.shape[:-2], float("inf"), dtype=candidates.dtype, device=candidates.device)
    return sq.flatten(-2).amin(-1)


def skew_select(candidates: Tensor, avoid: Tensor) -> int:
    """Eq. (skew): ``argmax_i min_{t, j} ||avoid_j - (a_i)_t||^2`` for ``candidates[N, H, D]``, ``avoid[M, D]``.

    With no avoidance point every candidate is equally good and the first one (index 0) is returned without
    computing any distance, so an unskewed policy pays nothing. Ties go to the lowest index.
    """
    if candidates.ndim != 3:
        raise ValueError(f"candidates must be [N, H, D], got shape {tuple(candidates.shape)}")
    if avoid.ndim != 2:
        raise ValueError(f"avoid must be [M, D], got shape {tuple(avoid.shape)}")
    if candidates.shape[0] == 0:
        raise ValueError("candidates must hold at least one action chunk")
    if avoid.shape[0] == 0:
        return 0
    return int(candidate_clearance(candidates, avoid).argmax().item())


def skew_select_batched(
    candidates: Tensor, avoid: Tensor, avoid_mask: Tensor | None = None, min_distance: float | None = None
) -> tuple[Tensor, Tensor]:
    """Per-env :func:`skew_select` for ``candidates[E, N, H, D]`` and padded ``avoid[E, M, D]``.

    Returns ``(index[E], clearance[E])``: the chosen candidate and its min squared distance to the env's
    avoidance set (``inf`` and index 0 for envs whose set is empty).

    ``min_distance`` (beyond the paper; None = Eq. skew): the first candidate whose points all stay at least this
    far from every failure point, and Eq. (skew)'s farthest one only where none does. The candidates are i.i.d.
    draws of the base policy, so the first that clears the failures is a draw from the base's own distribution
    restricted to chunks that avoid them (rejection sampling), where the farthest is the least typical draw.
    """
    if candidates.ndim != 4:
        raise ValueError(f"candidates must be [E, N, H, D], got shape {tuple(candidates.shape)}")
    if candidates.shape[1] == 0:
        raise ValueError("candidates must hold at least one action chunk per env")
    if min_distance is not None and not min_distance > 0:
        raise ValueError(f"min_distance must be > 0, got {min_distance}")
    clearance = candidate_clearance(candidates, avoid, avoid_mask)  # [E, N]
    best = clearance.argmax(-1)
    if min_distance is not None:
        clear = clearance >= min_distance**2
        first_clear = clear.to(torch.int8).argmax(-1)  # argmax returns the first maximum
        best = torch.where(clear.any(-1), first_clear, best)
    # argmax over an all-inf row already returns 0; keep that explicit for envs with an empty set.
    if avoid_mask is not None:
        best = torch.where(avoid_mask.any(-1), best, torch.zeros_like(best))
    return best, clearance.gather(-1, best.unsqueeze(-1)).squeeze(-1)


class AvoidanceMemory:
    """Per-env set ``S^avoid`` of failure points, padded into one tensor for :func:`skew_select_batched`."""

    def __init__(self, num_envs: int, dim: int, capacity: int = 8, dtype: torch.dtype = torch.float32) -> None:
        if num_envs < 1 or dim < 1 or capacity < 1:
            raise ValueError(f"num_envs, dim and capacity must be >= 1, got {num_envs}, {dim}, {capacity}")
        self.num_envs, self.dim = num_envs, dim
        self.points = torch.zeros(num_envs, capacity, dim, dtype=dtype)
        self.counts = torch.zeros(num_envs, dtype=torch.long)

    @property
    def mask(self) -> Tensor:
        """``[E, M]`` bool: which rows of :attr:`points` are real."""
        return torch.arange(self.points.shape[1]) < self.counts.unsqueeze(-1)

    def add(self, env_ids: Tensor, points: Tensor) -> None:
        """Append one point per listed env (the state at its trigger)."""
        env_ids = torch.as_tensor(env_ids, dtype=torch.long).flatten()
        points = torch.as_tensor(points, dtype=self.points.dtype).reshape(-1, self.dim)
        if env_ids.numel() != points.shape[0]:
            raise ValueError(f"got {env_ids.numel()} env ids but {points.shape[0]} points")
        _check_finite(points, "avoidance points")
        if env_ids.numel() == 0:
            return
        if env_ids.min() < 0 or env_ids.max() >= self.num_envs:
            raise ValueError(f"env ids must lie in [0, {self.num_envs}), got {env_ids.tolist()}")
        if env_ids.unique().numel() != env_ids.numel():
            raise ValueError(f"env ids must be distinct within one add, got {env_ids.tolist()}")
        needed = int(self.counts[env_ids].max()) + 1
        if needed > self.points.shape[1]:
            grown = torch.zeros(self.num_envs, max(needed, 2 * self.points.shape[1]), self.dim, dtype=self.points.dtype)
            grown[:, : self.points.shape[1]] = self.points
            self.points = grown
        self.points[env_ids, self.counts[env_ids]] = points
        self.counts[env_ids] += 1

    def env_points(self, env_id: int) -> Tensor:
        """The avoidance points of one env, ``[M_e, D]``."""
        return self.points[env_id, : self.counts[env_id]]

    def reset(self, env_ids=None) -> None:
        """Empty the sets of the given envs (all when ``None``), e.g. at a new episode."""
        if env_ids is None:
            self.counts.zero_()
        else:
            self.counts[torch.as_tensor(env_ids, dtype=torch.long)] = 0
