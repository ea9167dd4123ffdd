"""The sampler adapter of LeRobot's ``diffusion`` policy (U-Net, DDPM / DDIM)."""

from __future__ import annotations

from contextlib import contextmanager

import torch
from lerobot.utils.constants import OBS_IMAGES
from torch import Tensor

from lerobot_policy_bgr.bgr.sampler_base import ChunkSampler, missing_internals


class DiffusionSampler(ChunkSampler):
    """``DiffusionModel._prepare_global_conditioning`` encodes, ``DiffusionModel.conditional_sample`` denoises (the
    two halves of its ``generate_actions``); both take what bgr needs (``conditional_sample`` a noise tensor)."""

    policy_type = "diffusion"
    INTERNALS = ("_prepare_global_conditioning", "conditional_sample")

    @classmethod
    def steps_field(cls, config) -> str:
        return "num_inference_steps"

    @classmethod
    def max_steps_of(cls, config) -> int:
        return config.num_train_timesteps

    @classmethod
    def deterministic_of(cls, config) -> bool:
        # LeRobot's DDIM adds no noise after the first step; its DDPM draws fresh noise at every step
        return config.noise_scheduler_type == "DDIM"

    def check(self) -> None:
        model = getattr(self.policy, "diffusion", None)
        missing = ["diffusion"] if model is None else missing_internals(model, self.INTERNALS)
        if missing:
            raise RuntimeError(
                f"the bgr diffusion adapter calls DiffusionModel.{', '.join(self.INTERNALS)}, and this LeRobot's "
                f"diffusion policy lacks {missing}: this lerobot_policy_bgr was written for lerobot 0.6.1"
            )

    @property
    def noise_shape(self) -> tuple[int, ...]:
        return (self.config.horizon, self.config.action_feature.shape[0])

    def _model_batch(self, cond: dict[str, Tensor]) -> dict[str, Tensor]:
        """What ``DiffusionPolicy.predict_action_chunk`` hands its model for a batch of observation histories."""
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
