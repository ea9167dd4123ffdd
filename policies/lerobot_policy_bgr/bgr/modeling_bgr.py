"""The ``bgr`` policy: Algorithm 1 around any LeRobot diffusion policy, per env of a vectorised rollout."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_PREFIX
from torch import Tensor

from lerobot_bgr.algorithm import BGRController
from lerobot_bgr.recovery import ActionLayout, RetractRecovery
from lerobot_bgr.telemetry import StepRecord
from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig
from lerobot_policy_bgr.bgr.subpolicies import SubPolicy, check_compatibility, is_local, make_sub_policies


class _RolloutState:
    """Everything per batch row of a rollout: queues, base observation history, last action, telemetry."""

    def __init__(self, policy: BGRPolicy, num_envs: int) -> None:
        self.num_envs = num_envs
        self.controller = policy.make_controller(num_envs)
        base_cfg = policy.base.config
        self.n_obs = base_cfg.n_obs_steps
        self.chunk = base_cfg.n_action_steps
        self.action_dim = int(base_cfg.output_features[ACTION].shape[0])
        self.queue = torch.zeros(num_envs, self.chunk, self.action_dim)
        self.cursor = torch.full((num_envs,), self.chunk, dtype=torch.long)  # == chunk: empty
        self.history: dict[str, Tensor] = {}
        self.fresh = torch.ones(num_envs, dtype=torch.bool)  # history must restart from the next obs
        self.last_action: Tensor | None = None
        self.records: list[StepRecord] = []
        self.value_probs: list[Tensor] = []  # [num_envs, B] per step, with ``record_values``

    def push_history(self, obs: dict[str, Tensor]) -> None:
        """Append this step's (normalised) base inputs; envs flagged fresh get the obs copied n_obs times."""
        for key, x in obs.items():
            if key not in self.history:
                self.history[key] = x.unsqueeze(1).repeat(1, self.n_obs, *([1] * (x.ndim - 1)))
                continue
            h = torch.cat([self.history[key][:, 1:], x.unsqueeze(1)], dim=1)
            if self.fresh.any():
                h[self.fresh] = x[self.fresh].unsqueeze(1).expand_as(h[self.fresh])
            self.history[key] = h
        self.fresh[:] = False


class BGRPolicy(PreTrainedPolicy):
    """Bellman-Guided Retrials (BGR) around a diffusion base policy.

    Paper: "To Err is Robotic: Rapid Value-Based Trial-and-Error during Deployment" (Algorithm 1; the
    decisions themselves live in :class:`lerobot_bgr.BGRController`). Per env and step: the value head scores
    the observation, the progress monitor decides; on a trigger the queued actions are dropped, the retract
    recovery runs to completion, the failure point joins the env's avoidance set, and the base policy resumes
    with a fresh observation history. At each chunk boundary an env with an empty avoidance set samples one
    chunk; the others sample ``num_samples`` — all envs that need a chunk in one batched diffusion call — and
    execute the chunk farthest from their failures. Actions leave in raw (unnormalised) action space.
    """

    config_class = BGRConfig
    name = "bgr"

    def __init__(self, config: BGRConfig, dataset_stats=None, dataset_meta=None, **kwargs) -> None:
        super().__init__(config)
        self.config = config
        base, value = make_sub_policies(config, dataset_stats, dataset_meta)
        check_compatibility(config, base, value)
        # sub-policies as submodules (their weights are saved in subfolders); processors as plain attributes
        self.base, self.value = base.policy, value.policy
        self._base_io, self._value_io = base, value
        if not config.trains_base:
            self.base.requires_grad_(False)
        self._state: _RolloutState | None = None
        self._rerun = None
        self._last_records: list[StepRecord] = []
        self._last_value_probs: list[Tensor] = []

    # ------------------------------------------------------------------------------------ construction
    @property
    def base_sub(self) -> SubPolicy:
        return self._base_io

    @property
    def value_sub(self) -> SubPolicy:
        return self._value_io

    def monitor_kwargs(self) -> dict:
        """The ProgressMonitor's settings as this policy runs it (rate: the config's, else the value head's)."""
        cfg = self.config
        return {
            "expected_progress_per_step": cfg.expected_progress_per_step
            or self.value.config.expected_progress_per_step,
            "k": cfg.k,
            "n_std": cfg.n_std,
            "progress_ratio": cfg.progress_ratio,
            "num_bins": cfg.num_bins,
        }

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
        layout = ActionLayout(
            action_dim=int(self.base.config.output_features[ACTION].shape[0]),
            position=tuple(cfg.action_position_dims),
            rotation=None if cfg.action_rotation_dims is None else tuple(cfg.action_rotation_dims),
            gripper=cfg.gripper_index,
            gripper_open=cfg.gripper_open,
            lift_axis=cfg.lift_axis,
        )
        recovery = RetractRecovery(
            num_envs,
            layout,
            lift_height=cfg.lift_height if cfg.lift_axis is not None else 0.0,
            home_position=cfg.home_position,
            home_rotation=cfg.home_rotation,
            open_steps=cfg.recovery_open_steps if cfg.gripper_index is not None else 0,
            lift_steps=cfg.recovery_lift_steps,
            home_steps=cfg.recovery_home_steps,
            settle_steps=cfg.recovery_settle_steps,
        )
        return BGRController.from_mode(
            cfg.mode,
            num_envs,
            avoid_dim=len(cfg.avoid_state_dims),
            recovery=recovery,
            monitor_kwargs=monitor,
            interval_steps=interval,
            max_recoveries=cfg.max_recoveries,
        )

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
        self._state = None

    def _check_finite(self, batch: dict[str, Tensor]) -> None:
        for key, x in batch.items():
            if key.startswith(OBS_PREFIX) and isinstance(x, Tensor) and torch.is_floating_point(x):
                bad = ~torch.isfinite(x.reshape(x.shape[0], -1)).all(-1)
                if bad.any():
                    raise ValueError(f"observation {key} of env {bad.nonzero().flatten().tolist()} is NaN or inf")

    def _value_distribution(self, batch: dict[str, Tensor]) -> Tensor:
        probs = self.value.predict_value_distribution(self.value_sub.preprocessor(dict(batch)))
        bad = ~torch.isfinite(probs).all(-1)
        if bad.any():
            raise ValueError(f"the value head returned NaN for env {bad.nonzero().flatten().tolist()}")
        return probs.cpu()

    def _base_inputs(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        normed = self.base_sub.preprocessor(dict(batch))
        return {k: normed[k] for k in self.base.config.input_features}

    def sample_chunks(self, env_ids: Tensor, counts: Tensor, noise: Tensor | None = None) -> Tensor:
        """``counts[i]`` raw action chunks for each listed env in ONE diffusion call: ``[sum(counts), T, A]``.

        ``noise`` (``[sum(counts), horizon, A]``) fixes the initial diffusion noise, e.g. to compare with
        per-env calls; by default every row draws its own.
        """
        st = self._state
        rows = torch.repeat_interleave(env_ids, counts)
        cond = {k: h[rows.to(h.device)] for k, h in st.history.items()}
        actions = self.base.predict_action_chunk(cond, noise=noise)  # normalised [R, n_action_steps, A]
        return self.base_sub.postprocessor(actions).cpu()

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        batch = {k: v for k, v in batch.items() if k != ACTION}
        num_envs = next(v for k, v in batch.items() if k.startswith(OBS_PREFIX)).shape[0]
        if self._state is None or self._state.num_envs != num_envs:
            self._state = _RolloutState(self, num_envs)
        st, ctrl, cfg = self._state, self._state.controller, self.config
        self._check_finite(batch)
        st.push_history(self._base_inputs(batch))
        probs = self._value_distribution(batch) if ctrl.needs_values or cfg.record_values else None
        if cfg.record_values:
            st.value_probs.append(probs)

        # Lines 6-10: judge the step; on a trigger drop the queue and plan the retract.
        state = batch[cfg.avoid_state_key].cpu().float()
        last = st.last_action
        rot = None
        if cfg.action_rotation_dims is not None:
            lo, hi = cfg.action_rotation_dims
            rot = last[:, lo:hi] if last is not None else torch.zeros(num_envs, 3)
        closed = None
        if cfg.gripper_index is not None and last is not None:
            closed = (last[:, cfg.gripper_index] - cfg.gripper_open).abs() > 1e-6
        triggered = ctrl.observe(
            probs, state[:, list(cfg.avoid_state_dims)], state[:, list(cfg.eef_pos_state_dims)], rot, closed
        )
        st.cursor[triggered] = st.chunk
        actions = torch.empty(num_envs, st.action_dim)
        recovering = ctrl.recovering
        if recovering.any():
            ids = recovering.nonzero().flatten()
            actions[ids] = ctrl.recovery_actions(ids)
            st.fresh[ids] = True  # the base resumes from a fresh observation history

        # Lines 3-4: a chunk for every env whose queue ran out, in one batched call.
        chosen = torch.full((num_envs,), -1, dtype=torch.long)
        clearance = torch.full((num_envs,), float("nan"))
        need = ~recovering & (st.cursor >= st.chunk)
        if need.any():
            ids = need.nonzero().flatten()
            counts = ctrl.num_samples_for(ids, cfg.num_samples)
            chunks = self.sample_chunks(ids, counts)
            start = torch.cumsum(counts, 0) - counts
            pick = start.clone()
            skewed = counts > 1
            if skewed.any():
                n = cfg.num_samples
                rows = (start[skewed].unsqueeze(1) + torch.arange(n)).flatten()
                cands = chunks[rows].reshape(int(skewed.sum()), n, st.chunk, st.action_dim)
                idx, clear = ctrl.choose(ids[skewed], cands[..., list(cfg.skew_action_dims)])
                pick[skewed] = start[skewed] + idx
                chosen[ids[skewed]] = idx
                clearance[ids[skewed]] = clear
            chosen[ids[~skewed]] = 0
            st.queue[ids] = chunks[pick]
            st.cursor[ids] = 0
        acting = ~recovering
        if acting.any():
            ids = acting.nonzero().flatten()
            actions[ids] = st.queue[ids, st.cursor[ids]]
            st.cursor[ids] += 1
        st.last_action = actions.clone()
        records = ctrl.records(chosen, clearance, triggered)
        st.records.extend(records)
        if self._rerun is not None or cfg.rerun:
            self._log_rerun(batch, probs, records, chunks if need.any() else None, need)
        return actions.to(batch[cfg.avoid_state_key].device)

    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The base policy's next chunk (raw actions), unskewed: BGR acts step by step via select_action."""
        normed = self.base_sub.preprocessor(dict(batch))
        return self.base_sub.postprocessor(self.base.predict_action_chunk(normed))

    def _log_rerun(self, batch, probs, records, chunks, need) -> None:
        from lerobot_policy_bgr.bgr.rerun_log import RerunLogger

        if self._rerun is None:
            self._rerun = RerunLogger(self.config.rerun, self.config.rerun_env)
        self._rerun.log_step(self, batch, probs, records, chunks, need)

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

        cfg = dataclasses.replace(self.config, base_policy_path=None, value_policy_path=None)
        cfg.base, cfg.value = self.base.config, self.value.config
        cfg._save_pretrained(save_directory)
        self.base_sub.save(save_directory / "base")
        self.value_sub.save(save_directory / "value")
        for proc in make_bgr_pre_post_processors(cfg):
            proc.save_pretrained(save_directory)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config: BGRConfig | None = None, **kwargs) -> BGRPolicy:
        path = str(pretrained_name_or_path)
        if not is_local(path):
            from huggingface_hub import snapshot_download

            path = snapshot_download(
                path, revision=kwargs.pop("revision", None), allow_patterns=["*.json", "*.safetensors"]
            )
        if not os.path.isdir(path):
            raise FileNotFoundError(f"bgr checkpoint {path} does not exist")
        for sub in ("base", "value"):
            if not (Path(path) / sub).is_dir():
                raise FileNotFoundError(f"bgr checkpoint {path} has no {sub}/ sub-checkpoint")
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
