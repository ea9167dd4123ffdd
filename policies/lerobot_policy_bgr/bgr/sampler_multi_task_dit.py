"""The sampler adapter of LeRobot's ``multi_task_dit`` policy (a diffusion transformer, CLIP vision and text
encoders, task-string conditioned), for both of its objectives: ``diffusion`` (DDPM / DDIM) and
``flow_matching`` (an ODE integrated with Euler or RK4 steps).

Neither objective's ``conditional_sample`` takes a noise tensor, so :meth:`MultiTaskDiTSampler.draw` runs the loop
itself: the DDPM / DDIM loop of ``DiffusionObjective.conditional_sample`` (five lines, pinned to LeRobot's output
by ``tests/test_sampling.py``), and LeRobot's own integrators (``FlowMatchingObjective._euler_integrate`` /
``_rk4_integrate``, which take the initial point) for flow matching. The task's tokens (made by the base's
preprocessor from the ``task`` string) are per-episode context, not history: a chunk conditions on them, and a
missing task is refused rather than silently dropped (LeRobot's encoder skips the text when it is absent).
"""

from __future__ import annotations

from contextlib import contextmanager

import torch
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS
from torch import Tensor

from lerobot_policy_bgr.bgr.sampler_base import ChunkSampler, missing_internals


class MultiTaskDiTSampler(ChunkSampler):
    """``ObservationEncoder.encode`` encodes (state, cameras, task tokens); the denoiser / velocity field is the
    policy's ``noise_predictor``."""

    policy_type = "multi_task_dit"
    context_keys = (OBS_LANGUAGE_TOKENS, OBS_LANGUAGE_ATTENTION_MASK)
    POLICY_INTERNALS = ("_generate_actions", "_prepare_batch")
    OBJECTIVE_INTERNALS = {
        "diffusion": ("conditional_sample",),
        "flow_matching": ("_euler_integrate", "_rk4_integrate"),
    }

    @classmethod
    def steps_field(cls, config) -> str:
        return "num_integration_steps" if config.objective == "flow_matching" else "num_inference_steps"

    @classmethod
    def max_steps_of(cls, config) -> int | None:
        return None if config.objective == "flow_matching" else config.num_train_timesteps

    @classmethod
    def deterministic_of(cls, config) -> bool:
        # an ODE integrator is deterministic; DDIM adds no noise after the first step, DDPM at every step
        return config.objective == "flow_matching" or config.noise_scheduler_type == "DDIM"

    @classmethod
    def check_overrides(cls, config, scheduler_type: str | None) -> None:
        if scheduler_type is not None and config.objective == "flow_matching":
            raise ValueError(
                "--policy.base_noise_scheduler_type applies to a denoising base; this multi_task_dit base integrates "
                "a flow (objective=flow_matching): set its steps with --policy.base_num_inference_steps"
            )

    def check(self) -> None:
        p = self.policy
        missing = missing_internals(p, self.POLICY_INTERNALS)
        missing += [
            f"observation_encoder.{n}" for n in missing_internals(getattr(p, "observation_encoder", None), ("encode",))
        ]
        if not callable(getattr(p, "noise_predictor", None)):
            missing.append("noise_predictor")
        objective = getattr(p, "objective", None)
        missing += [
            f"objective.{n}" for n in missing_internals(objective, self.OBJECTIVE_INTERNALS[self.config.objective])
        ]
        if self.config.objective == "diffusion":
            scheduler = getattr(objective, "noise_scheduler", None)
            missing += [
                f"objective.noise_scheduler.{n}" for n in missing_internals(scheduler, ("set_timesteps", "step"))
            ]
            if not hasattr(objective, "num_inference_steps"):
                missing.append("objective.num_inference_steps")
        if missing:
            raise RuntimeError(
                f"the bgr multi_task_dit adapter calls MultiTaskDiTPolicy internals that this LeRobot lacks: "
                f"{missing}; this lerobot_policy_bgr was written for lerobot 0.6.1"
            )

    @property
    def noise_shape(self) -> tuple[int, ...]:
        return (self.config.horizon, self.config.action_feature.shape[0])

    def _rows(self, history: dict[str, Tensor], rows: Tensor) -> dict[str, Tensor]:
        missing = [k for k in self.context_keys if k not in history]
        if missing:
            raise ValueError(
                f"the multi_task_dit base conditions on the task string, and its preprocessor made no {missing}: "
                "the env or dataset must give a 'task' (LeRobot's encoder would silently drop the text)"
            )
        return self.policy._prepare_batch({k: h[rows.to(h.device)] for k, h in history.items()})

    def encode(self, history: dict[str, Tensor], env_ids: Tensor) -> Tensor:
        return self.policy.observation_encoder.encode(self._rows(history, env_ids))

    @contextmanager
    def _steps(self, steps: int | None):
        """The base's own step count, set to ``steps`` for the call and restored after it."""
        owner = self.config if self.config.objective == "flow_matching" else self.policy.objective
        name = self.steps_field(self.config)
        own = getattr(owner, name)
        if steps is not None:
            setattr(owner, name, steps)
        try:
            yield getattr(owner, name)
        finally:
            setattr(owner, name, own)

    def draw(self, cond: Tensor, counts: Tensor, noise: Tensor | None = None, steps: int | None = None) -> Tensor:
        cond = torch.repeat_interleave(cond, counts.to(cond.device), dim=0)
        model, objective = self.policy.noise_predictor, self.policy.objective
        param = next(model.parameters())
        if noise is None:  # as LeRobot's conditional_sample draws it
            noise = torch.randn((cond.shape[0], *self.noise_shape), dtype=param.dtype, device=param.device)
        x = noise.to(device=param.device, dtype=param.dtype)
        with self._steps(steps) as n:
            if self.config.objective == "flow_matching":
                grid = torch.linspace(0, 1, n + 1, device=param.device)
                integrate = (
                    objective._rk4_integrate if self.config.integration_method == "rk4" else objective._euler_integrate
                )
                x = integrate(model, x, grid, cond)
            else:  # DiffusionObjective.conditional_sample's loop, from the given noise
                scheduler = objective.noise_scheduler
                scheduler.set_timesteps(n)
                for t in scheduler.timesteps:
                    ts = torch.full(x.shape[:1], t, dtype=torch.long, device=x.device)
                    x = scheduler.step(model(x, ts, conditioning_vec=cond), t, x).prev_sample
        start = self.config.n_obs_steps - 1
        return x[:, start : start + self.config.n_action_steps]

    def reference(
        self, history: dict[str, Tensor], rows: Tensor, noise: Tensor | None = None, steps: int | None = None
    ) -> Tensor:
        """LeRobot's ``_generate_actions`` on the repeated rows (noise from torch's global generator); with given
        noise, the repeated rows each encoded on their own through :meth:`draw`."""
        if noise is not None:
            return self.draw(self.encode(history, rows), torch.ones_like(rows), noise, steps)
        with torch.no_grad(), self._steps(steps):
            return self.policy._generate_actions(self._rows(history, rows))
