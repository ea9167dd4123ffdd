"""A HiP-MDP in miniature to exercise Algorithm 1 without models or a simulator.

A point robot starts at home and must reach one of four goals; the hidden parameter ``z`` is which goals are
blocked by an invisible wall (the CaddyGrasp idea). A stand-in "diffusion policy" samples a straight chunk
towards a goal: uniformly from home (diverse strategies), committed to the goal it is heading for once away
from home (as a state-conditioned policy is). A stand-in "value head" returns a discretised Gaussian around
the true progress. Everything is seeded, so methods can be compared on matched pairs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from lerobot_bgr.action_space import ActionSpace
from lerobot_bgr.algorithm import BGRController, Mode
from lerobot_bgr.closed_loop import ClosedLoopRecovery
from lerobot_bgr.monitor import MonitorOptions
from lerobot_bgr.skew import SkewOptions
from lerobot_bgr.step_loop import BGRStepLoop
from lerobot_bgr.telemetry import StepRecord


@dataclass
class PointWorld:
    """Geometry and stand-in models of the toy task."""

    num_goals: int = 4
    num_blocked: int = 3
    step_size: float = 0.025  # an expert needs 1 / step_size = 40 steps
    wall_radius: float = 0.6  # blocked rays stop the robot at this distance from home
    chunk: int = 8
    commit: float = 12.0  # how strongly a chunk keeps the current heading once away from home
    value_std_bins: float = 1.5
    num_bins: int = 50

    @property
    def goals(self) -> Tensor:
        ang = torch.arange(self.num_goals) * 2 * math.pi / self.num_goals + math.pi / 4
        return torch.stack([ang.cos(), ang.sin()], -1)

    @property
    def expert_length(self) -> int:
        return round(1 / self.step_size)

    def sample_blocked(self, gen: torch.Generator) -> Tensor:
        """Hidden parameter z: a bool mask of blocked goals (never all of them)."""
        blocked = torch.zeros(self.num_goals, dtype=torch.bool)
        blocked[torch.randperm(self.num_goals, generator=gen)[: self.num_blocked]] = True
        return blocked

    def sample_chunks(self, pos: Tensor, n: int, gen: torch.Generator) -> Tensor:
        """``n`` candidate chunks ``[n, H, 2]`` of absolute positions from ``pos``."""
        r = pos.norm()
        if r < 0.05:
            probs = torch.full((self.num_goals,), 1 / self.num_goals)
        else:
            cos = (self.goals @ (pos / r)).clamp(-1, 1)
            probs = torch.softmax(self.commit * r * cos, 0)
        g = torch.multinomial(probs, n, replacement=True, generator=gen)
        direction = self.goals[g] - pos
        dist = direction.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        steps = torch.arange(1, self.chunk + 1).view(1, -1, 1) * self.step_size
        travel = torch.minimum(steps, dist.unsqueeze(1))
        jitter = 0.004 * torch.randn(n, self.chunk, 2, generator=gen)
        return pos + travel * (direction / dist).unsqueeze(1) + jitter

    def move(self, pos: Tensor, target: Tensor, blocked: Tensor) -> Tensor:
        """Track ``target`` but stop at the invisible wall on blocked goals' rays."""
        new = target.clone()
        r = new.norm()
        if r > self.wall_radius:
            cos = self.goals @ (new / r)
            nearest = int(cos.argmax())
            if blocked[nearest] and cos[nearest] > math.cos(math.pi / self.num_goals):
                new = new / r * self.wall_radius
        return new

    def progress(self, pos: Tensor) -> float:
        return float((1 - (self.goals - pos).norm(dim=-1).min()).clamp(0, 1))

    def success(self, pos: Tensor, blocked: Tensor) -> bool:
        d = (self.goals - pos).norm(dim=-1)
        i = int(d.argmin())
        return bool(d[i] < 0.05 and not blocked[i])

    def value_distribution(self, pos: Tensor, gen: torch.Generator) -> Tensor:
        """Stand-in value head: a discretised Gaussian around the true progress, with a little noise."""
        centre = self.progress(pos) * self.num_bins + 0.3 * float(torch.randn((), generator=gen))
        idx = torch.arange(self.num_bins) + 0.5
        logits = -0.5 * ((idx - centre) / self.value_std_bins) ** 2
        return torch.softmax(logits, 0)


@dataclass
class EpisodeResult:
    success: bool
    steps: int
    recoveries: int
    trigger_steps: list[int]
    path: Tensor
    avoid: Tensor
    blocked: Tensor
    records: list[StepRecord] = field(default_factory=list)


def run_episode(
    world: PointWorld,
    mode: Mode,
    seed: int,
    *,
    horizon: int = 250,
    k: int = 10,
    n_std: float = 2.0,
    num_samples: int = 10,
    interval_steps: int | None = None,
    skew_points: str = "chunk",
    heading_gain: float = 1.0,
) -> EpisodeResult:
    """One matched-seed episode: the blocked set and the policy's noise depend only on ``seed``
    (``skew_points`` / ``heading_gain``: which points of a candidate skew judges, see
    :func:`lerobot_bgr.skew.strategy_points`)."""
    env_gen = torch.Generator().manual_seed(seed)
    blocked = world.sample_blocked(env_gen)
    pol_gen = torch.Generator().manual_seed(10_000 + seed)
    space = ActionSpace("absolute_ee", action_dim=2, state_dim=2, position=(0, 1), state_position=(0, 1))
    recovery = ClosedLoopRecovery(
        1, space, home_position=(0.0, 0.0), lift_height=0.0, settle_steps=0, max_step=2 * world.step_size
    )
    ctrl = BGRController.from_mode(
        mode,
        1,
        avoid_dim=2,
        recovery=recovery,
        monitor=MonitorOptions(k=k, n_std=n_std, expected_progress_per_step=world.step_size),
        interval_steps=interval_steps or world.expert_length + 20,
    )
    skew = SkewOptions(points=skew_points, heading_gain=heading_gain)
    loop = BGRStepLoop(ctrl, space, chunk_size=world.chunk, num_samples=num_samples, skew=skew)
    pos = torch.zeros(2)
    path, records = [pos.clone()], []

    def finish(success: bool, steps: int) -> EpisodeResult:
        return EpisodeResult(
            success,
            steps,
            int(ctrl.recoveries[0]),
            ctrl.trigger_steps[0],
            torch.stack(path),
            ctrl.memory.env_points(0).clone(),
            blocked,
            records,
        )

    def sample(env_ids: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
        return world.sample_chunks(pos, int(counts[0]), pol_gen)

    def values(due: torch.Tensor) -> torch.Tensor | None:
        return world.value_distribution(pos, pol_gen).unsqueeze(0) if due.any() else None

    for t in range(horizon):
        out = loop.step(pos.unsqueeze(0), values, sample)
        records.extend(out.records)
        pos = world.move(pos, out.actions[0], blocked)
        path.append(pos.clone())
        if world.success(pos, blocked):
            return finish(True, t + 1)
    return finish(False, horizon)
