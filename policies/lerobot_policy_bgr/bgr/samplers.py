"""The sampler seam: what bgr needs from a base policy type, one adapter per LeRobot type.

BGR draws N chunks for an env that has failed (Algorithm 1, line 3). All N share the env's observation history,
so an adapter splits the base's sampler in two: :meth:`ChunkSampler.encode` (the observation encoding, for a
camera policy the dearer half) once per env, and :meth:`ChunkSampler.draw` (the denoising loop) from given
initial noise, optionally in fewer steps for the candidates. :meth:`ChunkSampler.reference` is the policy's own
public ``predict_action_chunk`` on repeated rows, the output the split must equal.

LeRobot's internals appear only in the adapters, and an adapter checks at build (:meth:`ChunkSampler.check`) that
the internals it calls still exist, so a LeRobot change fails loudly when the policy is built instead of
degrading silently. A policy type without an adapter is refused with a message naming what a base must provide.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from contextlib import contextmanager
from typing import ClassVar

import torch
from torch import Tensor


class ChunkSampler(ABC):
    """Encode an env's observations once; draw chunks from that encoding with given noise (normalised actions)."""

    policy_type: ClassVar[str]  # the LeRobot policy type this adapter samples
    steps_flag: ClassVar[str]  # the base config field that counts its sampler's steps

    def __init__(self, policy) -> None:
        self.policy = policy
        self.check()

    @property
    def config(self):
        return self.policy.config

    @abstractmethod
    def check(self) -> None:
        """Raise if the LeRobot internals this adapter calls are gone (a LeRobot version it was not written for)."""

    @property
    @abstractmethod
    def noise_shape(self) -> tuple[int, ...]:
        """The shape of one chunk's initial noise."""

    @property
    @abstractmethod
    def deterministic(self) -> bool:
        """Whether a chunk is a function of its initial noise alone (so per-env noise streams are exact)."""

    @property
    @abstractmethod
    def max_steps(self) -> int:
        """The most sampler steps the base supports (candidate steps are checked against it)."""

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
        """The policy's public sampler on the repeated rows ``rows`` of the history (what :meth:`draw` equals)."""


def _missing(obj, names: tuple[str, ...]) -> list[str]:
    return [n for n in names if not callable(getattr(obj, n, None))]


class DiffusionSampler(ChunkSampler):
    """LeRobot's ``diffusion`` policy (U-Net, DDPM / DDIM): ``DiffusionModel._prepare_global_conditioning`` encodes,
    ``DiffusionModel.conditional_sample`` denoises (the two halves of its ``generate_actions``)."""

    policy_type = "diffusion"
    steps_flag = "num_inference_steps"
    INTERNALS = ("_prepare_global_conditioning", "conditional_sample")

    def check(self) -> None:
        model = getattr(self.policy, "diffusion", None)
        missing = ["diffusion"] if model is None else _missing(model, self.INTERNALS)
        if missing:
            raise RuntimeError(
                f"the bgr diffusion adapter calls DiffusionModel.{', '.join(self.INTERNALS)}, and this LeRobot's "
                f"diffusion policy lacks {missing}: this lerobot_policy_bgr was written for lerobot 0.6.1"
            )

    @property
    def noise_shape(self) -> tuple[int, ...]:
        return (self.config.horizon, self.config.action_feature.shape[0])

    @property
    def deterministic(self) -> bool:
        # LeRobot's DDIM adds no noise after the first step; its DDPM draws fresh noise at every step
        return self.config.noise_scheduler_type == "DDIM"

    @property
    def max_steps(self) -> int:
        return self.config.num_train_timesteps

    def _model_batch(self, cond: dict[str, Tensor]) -> dict[str, Tensor]:
        """What ``DiffusionPolicy.predict_action_chunk`` hands its model for a batch of observation histories."""
        from lerobot.utils.constants import OBS_IMAGES

        batch = dict(cond)
        if self.config.image_features:
            batch[OBS_IMAGES] = torch.stack([batch[key] for key in self.config.image_features], dim=-4)
        return batch

    def encode(self, history: dict[str, Tensor], env_ids: Tensor) -> Tensor:
        cond = {k: h[env_ids.to(h.device)] for k, h in history.items()}
        return self.policy.diffusion._prepare_global_conditioning(self._model_batch(cond))

    @contextmanager
    def _steps(self, steps: int | None):
        model = self.policy.diffusion
        own = model.num_inference_steps
        if steps is not None:
            model.num_inference_steps = steps
        try:
            yield
        finally:
            model.num_inference_steps = own

    def draw(self, cond: Tensor, counts: Tensor, noise: Tensor | None = None, steps: int | None = None) -> Tensor:
        global_cond = torch.repeat_interleave(cond, counts.to(cond.device), dim=0)
        with self._steps(steps):
            sample = self.policy.diffusion.conditional_sample(int(counts.sum()), global_cond=global_cond, noise=noise)
        start = self.config.n_obs_steps - 1
        return sample[:, start : start + self.config.n_action_steps]

    def reference(
        self, history: dict[str, Tensor], rows: Tensor, noise: Tensor | None = None, steps: int | None = None
    ) -> Tensor:
        with self._steps(steps):
            return self.policy.predict_action_chunk({k: h[rows.to(h.device)] for k, h in history.items()}, noise=noise)


SAMPLERS: dict[str, type[ChunkSampler]] = {cls.policy_type: cls for cls in (DiffusionSampler,)}


def sampler_for(policy) -> ChunkSampler:
    """The adapter of ``policy``'s type, or a message naming what a base must provide."""
    kind = getattr(getattr(policy, "config", None), "type", None)
    if kind not in SAMPLERS:
        raise ValueError(
            f"bgr cannot wrap a {kind!r} base: it needs a policy that samples action chunks from noise (so that N "
            f"candidates can be drawn per env, from one observation encoding, with given initial noise); adapters "
            f"exist for {', '.join(SAMPLERS)}"
        )
    return SAMPLERS[kind](policy)
