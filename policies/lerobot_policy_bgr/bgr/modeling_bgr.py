"""The ``bgr`` policy: Algorithm 1 around any LeRobot diffusion policy, per env of a vectorised rollout."""

import dataclasses
import logging
from pathlib import Path

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_PREFIX
from torch import Tensor

from lerobot_bgr.action_space import ActionSpace
from lerobot_bgr.algorithm import BGRController
from lerobot_bgr.monitor import ProgressMonitor, judge_mask
from lerobot_bgr.step_loop import BGRStepLoop
from lerobot_bgr.telemetry import StepRecord
from lerobot_policy_bgr.bgr.configuration_bgr import CONFIG_VERSION, BGRConfig
from lerobot_policy_bgr.bgr.geometry import check_ranges
from lerobot_policy_bgr.bgr.rollout_state import RolloutState, TelemetryFile, check_inputs
from lerobot_policy_bgr.bgr.samplers import sampler_for
from lerobot_policy_bgr.bgr.sampling import NoiseStreams, generate_candidates
from lerobot_policy_bgr.bgr.subpolicies import SubPolicy, check_compatibility, make_sub_policies
from lerobot_policy_bgr.checkpoint_safety import check_bgr_checkpoint, local_checkpoint


class BGRPolicy(PreTrainedPolicy):
    """Bellman-Guided Retrials (BGR) around a diffusion base policy.

    Paper: "To Err is Robotic: Rapid Value-Based Trial-and-Error during Deployment" (Algorithm 1, run step by
    step by :class:`lerobot_bgr.step_loop.BGRStepLoop`). This adapter feeds the loop: the value head's
    distribution of each observation, the observed state, and a sampler that draws chunks from the base
    policy — all envs that need a chunk in one batched diffusion call. Actions leave in raw action space.

    Built from a config with features but without dataset statistics or checkpoints (LeRobot's policy
    contract), it is not :attr:`ready` and refuses to act until it is trained or loads sub-policies.
    """

    config_class = BGRConfig
    name = "bgr"

    def __init__(self, config: BGRConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate()
        self.config = config
        base, value = make_sub_policies(config, dataset_stats, dataset_meta)
        check_compatibility(config, base, value)
        logging.getLogger(__name__).info(
            "bgr: base policy %s, value head %s",
            config.base_policy_path or "built fresh (trained here)",
            config.value_policy_path or "built fresh (trained here)",
        )
        # sub-policies as submodules (their weights are saved in subfolders); processors as plain attributes
        self.base, self.value = base.policy, value.policy
        self._base_io, self._value_io = base, value
        self.sampler = sampler_for(self.base)  # the base type's adapter (lerobot_policy_bgr.bgr.samplers), or refused
        if not config.trains_base:
            self.base.requires_grad_(False)
        # geometry is checked against the real features as soon as the policy could act
        self.action_space: ActionSpace | None = None
        if self.ready:
            self.action_space = self.build_action_space()
            self.make_step_loop(1)  # home, skew scale, recovery, monitor: refused now rather than at step 1
        self._state: RolloutState | None = None
        self._noise: NoiseStreams | None = None  # per-env noise streams of this rollout (seed_noise)
        self._rerun = None
        self._last_records: list[StepRecord] = []
        self._episode = 0  # rollouts since construction (telemetry_path's episode index)
        self._telemetry = TelemetryFile(config.telemetry_path) if config.telemetry_path else None
        self._last_value_probs: list[Tensor] = []

    # ------------------------------------------------------------------------------------ construction
    @property
    def base_sub(self) -> SubPolicy:
        return self._base_io

    @property
    def value_sub(self) -> SubPolicy:
        return self._value_io

    @property
    def ready(self) -> bool:
        """Whether both sub-policies carry normalisation statistics (trained, or loaded from checkpoints)."""
        return self._base_io.ready and self._value_io.ready

    def build_action_space(self) -> ActionSpace:
        """The declared action space on the base's real sizes, checked against the demos' ranges."""
        cfg = self.config.action_space
        action_dim = int(self.base.config.output_features[ACTION].shape[0])
        state_dim = int(self.base.config.input_features[cfg.state_key].shape[0])
        vcfg = self.value.config
        stats = self.base_sub.stats()
        act = stats.get(ACTION, {})
        action_range = (act["min"], act["max"]) if "min" in act and "max" in act else None
        space = cfg.build(action_dim, state_dim, vcfg.action_names, vcfg.start_action_mean, action_range)
        if cfg.check_ranges:
            check_ranges(space, act, stats.get(cfg.state_key, {}), cfg.state_key)
        return space

    def monitor_kwargs(self) -> dict:
        """The ProgressMonitor's settings as this policy runs it (rate: the config's, else the value head's)."""
        cfg = self.config
        rate = cfg.expected_progress_per_step or self.value.config.expected_progress_per_step
        return ProgressMonitor.options_kwargs(cfg.monitor_options(), rate, cfg.num_bins)

    def judged_steps(self, grasped: Tensor, lag: Tensor) -> Tensor | None:
        """Where this policy's monitor may trigger (``--policy.judge``), from an attempt's grasp and lag signals
        (:func:`~lerobot_bgr.step_loop.attempt_signals`, or an evaluation's ``attempt_traces``): what a
        calibration restricts each rollout's score to. None under the paper's rule (every step)."""
        return judge_mask(self.config.judge, grasped, lag, self.config.action_space.obstruction_lag)

    def home_position(self, space: ActionSpace) -> Tensor | None:
        """The recovery's home: the config's, else the demos' mean start state (recorded by the value head);
        None where neither is known (closed loop: the episode's own start; open loop: stay lifted)."""
        home = self.config.recovery.home_position
        if home is not None:
            return torch.tensor(home, dtype=torch.float32)
        start = self.value.config.start_state_mean
        if self.config.recovery.mode == "closed_loop" and start is not None:
            if len(start) != space.state_dim:
                raise ValueError(
                    f"the value head's start_state_mean has {len(start)} values, {space.state_dim} expected"
                )
            return torch.tensor(start, dtype=torch.float32)[list(space.state_position)]
        return None

    def skew_scale(self, space: ActionSpace) -> Tensor | None:
        """Eq. skew's per-dim distance scale: the config's; for joints, each joint's range in the base's
        training statistics (joints differ in reach); else 1."""
        scale = self.config.skew.scale
        if scale is not None:
            if len(scale) != space.position_dim:
                raise ValueError(f"--policy.skew.scale needs {space.position_dim} values, got {len(scale)}")
            return torch.tensor(scale, dtype=torch.float32)
        if space.kind != "joint_position":
            return None
        stats = self.base_sub.stats().get(self.config.action_space.state_key, {})
        if "min" not in stats or "max" not in stats:
            return None
        rng = (torch.as_tensor(stats["max"]) - torch.as_tensor(stats["min"])).float()[list(space.state_position)]
        return rng.clamp_min(1e-3)

    def make_recovery(self, num_envs: int, space: ActionSpace):
        """The recovery ``--policy.recovery.*`` describes, homed at :meth:`home_position`."""
        return self.config.recovery.build(num_envs, space, self.home_position(space))

    def make_controller(self, num_envs: int) -> BGRController:
        cfg, vcfg = self.config, self.value.config
        monitor = self.monitor_kwargs()
        if cfg.mode in ("bgr", "bgr_no_skew") and monitor["expected_progress_per_step"] is None:
            raise ValueError(
                "bgr needs expected_progress_per_step: set --policy.expected_progress_per_step or use a value "
                "head trained by this plugin (it records the demo length)"
            )
        interval = cfg.interval_steps
        if cfg.mode == "interval" and interval is None:
            if vcfg.episode_length_mean is None:
                raise ValueError("mode 'interval' needs --policy.interval_steps (the value head has no demo lengths)")
            interval = round(vcfg.episode_length_mean) + cfg.interval_buffer
        space = self._require_action_space()
        return BGRController.from_mode(
            cfg.mode,
            num_envs,
            avoid_dim=space.position_dim,
            recovery=self.make_recovery(num_envs, space),
            monitor=cfg.monitor_options(),
            expected_progress_per_step=monitor["expected_progress_per_step"],
            num_bins=cfg.num_bins,
            interval_steps=interval,
        )

    def make_step_loop(self, num_envs: int) -> BGRStepLoop:
        space = self._require_action_space()
        return BGRStepLoop(
            self.make_controller(num_envs),
            space,
            chunk_size=self.base.config.n_action_steps,
            num_samples=self.config.num_samples,
            skew=self.config.skew,
            skew_scale=self.skew_scale(space),
            judge=self.config.judge,
            obstruction_lag=self.config.action_space.obstruction_lag,
        )

    def _require_action_space(self) -> ActionSpace:
        if not self.ready:
            raise RuntimeError(
                "this bgr policy was built without trained sub-policies (no dataset statistics): train it with "
                "lerobot-train --policy.type=bgr, or give --policy.base_policy_path and --policy.value_policy_path"
            )
        if self.action_space is None:
            self.action_space = self.build_action_space()
        return self.action_space

    @property
    def step_loop(self) -> BGRStepLoop | None:
        """The current rollout's step loop (None before the first step of a rollout)."""
        return None if self._state is None else self._state.loop

    @property
    def controller(self) -> BGRController | None:
        return None if self._state is None else self._state.controller

    @property
    def telemetry(self) -> list[StepRecord]:
        """Step records of the current rollout (of the last one right after a reset), all envs."""
        return self._state.records if self._state is not None else self._last_records

    def value_trace(self) -> Tensor:
        """``[steps, num_envs, B]`` value distributions of the current (or, right after a reset, the last)
        rollout; needs ``record_values`` (base and interval modes do not run the value head otherwise)."""
        if not self.config.record_values:
            raise ValueError("value_trace needs --policy.record_values=true")
        probs = self._state.value_probs if self._state is not None else self._last_value_probs
        if not probs:
            raise ValueError("no rollout steps recorded yet")
        return torch.stack(probs)

    # -------------------------------------------------------------------------------------- rollout
    def reset(self) -> None:
        """A new batched rollout: all per-env state goes (lerobot-eval calls this once per rollout)."""
        if self._state is not None:
            self._last_records = self._state.records
            self._last_value_probs = self._state.value_probs
            self._episode += 1
        self._state = None
        self._noise = None

    def seed_noise(self, seeds) -> None:
        """Until the next :meth:`reset`, env ``i`` of the rollout draws its diffusion noise from a stream seeded
        by ``seeds[i]`` (common random numbers for comparing methods on matched start states; refused for a
        base that does not denoise deterministically: :class:`~lerobot_policy_bgr.bgr.sampling.NoiseStreams`)."""
        self._noise = NoiseStreams(self.sampler, seeds)

    def _check_finite(self, batch: dict[str, Tensor]) -> None:
        for key, x in batch.items():
            if key.startswith(OBS_PREFIX) and isinstance(x, Tensor) and torch.is_floating_point(x):
                bad = ~torch.isfinite(x.reshape(x.shape[0], -1)).all(-1)
                if bad.any():
                    raise ValueError(f"observation {key} of env {bad.nonzero().flatten().tolist()} is NaN or inf")

    def _values_due(self, batch: dict[str, Tensor], due: Tensor) -> Tensor | None:
        """``[num_envs, B]`` value distributions of the envs the monitor scores now (all with
        ``record_values``); the other rows are NaN and never read. None where no env is due."""
        if self.config.record_values:
            return self._value_distribution(batch)
        if not due.any():
            return None
        if due.all():
            return self._value_distribution(batch)
        rows, n = due.nonzero().flatten(), due.numel()
        sub = {}
        for key, v in batch.items():  # per-env entries (tensors, task strings) for the due rows only
            if isinstance(v, Tensor) and v.ndim and v.shape[0] == n:
                sub[key] = v[rows.to(v.device)]
            elif isinstance(v, list | tuple) and len(v) == n:
                sub[key] = [v[i] for i in rows.tolist()]
            else:
                sub[key] = v
        probs = torch.full((due.numel(), self.config.num_bins), float("nan"))
        probs[rows] = self._value_distribution(sub)
        return probs

    def _value_distribution(self, batch: dict[str, Tensor]) -> Tensor:
        probs = self.value.predict_value_distribution(self.value_sub.preprocessor(dict(batch)))
        bad = ~torch.isfinite(probs).all(-1)
        if bad.any():
            raise ValueError(f"the value head returned NaN for env {bad.nonzero().flatten().tolist()}")
        return probs.cpu()

    def _base_inputs(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        normed = self.base_sub.preprocessor(dict(batch))
        keys = [*self.sampler.history_keys, *(k for k in self.sampler.context_keys if k in normed)]
        return {k: normed[k] for k in keys}

    def sample_chunks(self, env_ids: Tensor, counts: Tensor, noise: Tensor | None = None) -> Tensor:
        """``counts[i]`` raw action chunks for each listed env in ONE diffusion call: ``[sum(counts), T, A]``.

        ``noise`` (``[sum(counts), horizon, A]``) fixes the initial diffusion noise, e.g. to compare with
        per-env calls; by default every row draws its own, from each env's stream after :meth:`seed_noise`.
        """
        rows = torch.repeat_interleave(env_ids, counts)
        if noise is None and self._noise is not None:
            noise = self._noise.draw(env_ids, counts).to(next(self.base.parameters()).device)
        # normalised [R, n_action_steps, A]; each env's observations encoded once for all its candidates, which
        # are denoised in candidate_num_inference_steps steps where set
        cfg = self.config
        steps = cfg.candidate_num_inference_steps
        actions = generate_candidates(self.sampler, self._state.history, env_ids, counts, noise, cfg.encode_once, steps)
        chunks = self.base_sub.postprocessor(actions).cpu()
        bad = ~torch.isfinite(chunks.flatten(1)).all(-1)
        if bad.any():
            envs = sorted(set(rows[bad].tolist()))
            raise ValueError(f"the base policy produced a non-finite action chunk for env {envs}")
        return chunks

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        batch = {k: v for k, v in batch.items() if k != ACTION}
        num_envs = next(v for k, v in batch.items() if k.startswith(OBS_PREFIX)).shape[0]
        if self._state is None or self._state.num_envs != num_envs:
            check_inputs(self.config, self.base.config, self.value.config, batch)  # what the robot or env gives
            self._state = RolloutState(self.make_step_loop(num_envs), self.base.config.n_obs_steps)
        st, cfg = self._state, self.config
        self._check_finite(batch)
        st.push_history(self._base_inputs(batch), self.sampler.context_keys)
        state = batch[cfg.action_space.state_key].cpu().float()
        out = st.loop.step(state, lambda due: self._values_due(batch, due), self.sample_chunks)
        probs = st.loop.last_value_probs
        if cfg.record_values:
            st.value_probs.append(probs)
        st.keep(out.records, cfg.telemetry_max_records)
        if cfg.telemetry_path:
            self._telemetry.write(out.records, self._episode)
        if self._rerun is not None or cfg.rerun:
            self._log_rerun(batch, probs, out)
        return out.actions.to(batch[cfg.action_space.state_key].device)

    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The base policy's next chunk (raw actions), unskewed: BGR acts step by step via select_action."""
        normed = self.base_sub.preprocessor(dict(batch))
        return self.base_sub.postprocessor(self.base.predict_action_chunk(normed))

    def _log_rerun(self, batch, probs, out) -> None:
        from lerobot_policy_bgr.bgr.rerun_log import RerunLogger

        if self._rerun is None:
            self._rerun = RerunLogger(self.config.rerun, self.config.rerun_env)
        keys = self.value.config.value_image_keys + list(self.base.config.image_features)
        self._rerun.log_step(self._state.loop, out, batch, probs, keys)

    # ------------------------------------------------------------------------------------- training
    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """Joint loss: diffusion (unless the base is frozen) + value head, each logged on its own."""
        info: dict[str, float] = {}
        loss = torch.zeros((), device=next(self.value.parameters()).device)
        if self.config.trains_base:
            base_loss, _ = self.base.forward(self.base_sub.preprocessor(dict(batch)))
            loss = loss + base_loss
            info["base_loss"] = float(base_loss.detach())
        current = {}
        timed = self.config.observation_delta_indices is not None
        for k, v in batch.items():
            if k == ACTION or k.startswith(ACTION + "_") or k.endswith("_is_pad"):
                continue
            current[k] = v[:, -1] if timed and k.startswith(OBS_PREFIX) else v
        value_loss, value_info = self.value.forward(self.value_sub.preprocessor(current))
        info["value_loss"] = float(value_loss.detach())
        info.update({f"value_{k}": v for k, v in value_info.items()})
        return loss + value_loss, info

    def get_optim_params(self) -> list[dict]:
        groups = [
            {"params": [p for p in self.value.parameters() if p.requires_grad], "lr": self.config.value_optimizer_lr}
        ]
        if self.config.trains_base:
            groups.insert(0, {"params": [p for p in self.base.parameters() if p.requires_grad]})
        return groups

    # --------------------------------------------------------------------------------- checkpoints
    def _save_pretrained(self, save_directory: Path, state_dict=None) -> None:
        """config.json + ``base/`` and ``value/`` sub-checkpoints with their processors; no pickles."""
        from lerobot_policy_bgr.bgr.processor_bgr import make_bgr_pre_post_processors

        cfg = dataclasses.replace(
            self.config, base_policy_path=None, value_policy_path=None, config_version=CONFIG_VERSION
        )
        cfg.base, cfg.value = self.base.config, self.value.config
        cfg._save_pretrained(save_directory)
        self.base_sub.save(save_directory / "base")
        self.value_sub.save(save_directory / "value")
        for proc in make_bgr_pre_post_processors(cfg):
            proc.save_pretrained(save_directory)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config: BGRConfig | None = None, **kwargs) -> "BGRPolicy":
        path = local_checkpoint(str(pretrained_name_or_path), kwargs.pop("revision", None))
        check_bgr_checkpoint(path)  # its own config and processors, and both sub-checkpoints
        if config is None:
            config = BGRConfig.from_pretrained(path)
        config = dataclasses.replace(
            config, base_policy_path=str(Path(path) / "base"), value_policy_path=str(Path(path) / "value")
        )
        kwargs = {k: v for k, v in kwargs.items() if k in ("dataset_stats", "dataset_meta")}
        policy = cls(config, **kwargs)
        policy.to(config.device)
        policy.eval()
        return policy
