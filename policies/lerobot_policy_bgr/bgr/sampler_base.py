"""The sampler seam: what bgr needs from a base policy type (one adapter per LeRobot type implements it).

BGR draws N chunks for an env that has failed (Algorithm 1, line 3). All N share the env's observation history,
so an adapter splits the base's sampler in two: :meth:`ChunkSampler.encode` (the observation encoding, for a
camera policy the dearer half) once per env, and :meth:`ChunkSampler.draw` (the denoising or integration loop)
from given initial noise, optionally in fewer steps for the candidates. :meth:`ChunkSampler.reference` is the
policy's own sampler on repeated rows, the output the split must equal.

LeRobot's internals appear only in the adapters, and an adapter checks at build (:meth:`ChunkSampler.check`) that
the internals it calls still exist, so a LeRobot change fails loudly when the policy is built instead of
degrading silently. What the config alone decides (which field counts the sampler's steps, their maximum,
whether a chunk is a function of its initial noise) are class methods, so ``BGRConfig.validate`` checks the
flags before any model exists.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

from torch import Tensor


def missing_internals(obj, names: tuple[str, ...]) -> list[str]:
    """The names of ``names`` that ``obj`` does not have as callables."""
    return [n for n in names if not callable(getattr(obj, n, None))]


class ChunkSampler(ABC):
    """Encode an env's observations once; draw chunks from that encoding with given noise (normalised actions)."""

    policy_type: ClassVar[str]  # the LeRobot policy type this adapter samples
    # base inputs that are not stacked over time: kept as the latest value per env (e.g. a task's tokens)
    context_keys: ClassVar[tuple[str, ...]] = ()

    def __init__(self, policy) -> None:
        self.policy = policy
        self.check()

    @property
    def config(self):
        return self.policy.config

    # ------------------------------------------------------------------ what the config alone decides
    @classmethod
    @abstractmethod
    def steps_field(cls, config) -> str:
        """The base config field that counts its sampler's steps (``--policy.base_num_inference_steps`` sets it)."""

    @classmethod
    @abstractmethod
    def max_steps_of(cls, config) -> int | None:
        """The most sampler steps the base supports (None: any number)."""

    @classmethod
    @abstractmethod
    def deterministic_of(cls, config) -> bool:
        """Whether a chunk is a function of its initial noise alone (so per-env noise streams are exact)."""

    @classmethod
    def check_overrides(cls, config, scheduler_type: str | None) -> None:
        """Raise if ``--policy.base_noise_scheduler_type`` cannot apply to this base (default: it has no such
        field)."""
        if scheduler_type is not None and not hasattr(config, "noise_scheduler_type"):
            raise ValueError(
                f"--policy.base_noise_scheduler_type applies to a denoising base; this {cls.policy_type} base has "
                "no noise scheduler"
            )

    # ------------------------------------------------------------------ the adapter proper
    @abstractmethod
    def check(self) -> None:
        """Raise if the LeRobot internals this adapter calls are gone (a LeRobot version it was not written for)."""

    @property
    def deterministic(self) -> bool:
        return self.deterministic_of(self.config)

    @property
    def max_steps(self) -> int | None:
        return self.max_steps_of(self.config)

    @property
    def history_keys(self) -> list[str]:
        """The base inputs kept over its ``n_obs_steps`` (its input features)."""
        return list(self.config.input_features)

    @property
    @abstractmethod
    def noise_shape(self) -> tuple[int, ...]:
        """The shape of one chunk's initial noise."""

    @abstractmethod
    def encode(self, history: dict[str, Tensor], env_ids: Tensor) -> Tensor:
        """``[n, ...]`` conditioning of the listed envs from their (normalised) observation histories."""

    @abstractmethod
    def draw(self, cond: Tensor, counts: Tensor, noise: Tensor | None = None, steps: int | None = None) -> Tensor:
        """``counts[i]`` chunks from ``cond[i]`` (``[sum(counts), n_action_steps, A]``); ``steps`` None: the base's."""

    @abstractmethod
    def reference(
        self, history: dict[str, Tensor], rows: Tensor, noise: Tensor | None = None, steps: int | None = None
    ) -> Tensor:
        """The policy's own sampler on the repeated rows ``rows`` of the history (what :meth:`draw` equals)."""
