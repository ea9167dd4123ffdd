"""What a ``bgr`` rollout keeps per batch row, and the checks and files around it.

:class:`RolloutState` holds the step loop, the base's observation history and the step records of one batched
rollout (``BGRPolicy.reset`` starts a new one); :class:`TelemetryFile` appends every record to
``--policy.telemetry_path``; :func:`check_inputs` names the observation keys a robot or env does not give.
"""

import json
import logging
from pathlib import Path

import torch
from lerobot.utils.constants import OBS_ENV_STATE, OBS_PREFIX
from torch import Tensor

from lerobot_bgr.algorithm import BGRController
from lerobot_bgr.step_loop import BGRStepLoop
from lerobot_bgr.telemetry import StepRecord


class RolloutState:
    """Everything per batch row of a rollout: the step loop, the base's observation history, telemetry."""

    def __init__(self, loop: BGRStepLoop, n_obs_steps: int) -> None:
        self.num_envs = loop.num_envs
        self.loop = loop
        self.n_obs = n_obs_steps
        self.history: dict[str, Tensor] = {}
        self.records: list[StepRecord] = []
        self.records_dropped = 0  # the oldest records dropped past telemetry_max_records
        self.value_probs: list[Tensor] = []  # [num_envs, B] per step, with ``record_values``

    @property
    def controller(self) -> BGRController:
        return self.loop.controller

    def push_history(self, obs: dict[str, Tensor], context_keys: tuple[str, ...] = ()) -> None:
        """Append this step's (normalised) base inputs; envs the loop flags fresh get the obs copied n_obs times.
        ``context_keys`` (e.g. a task's tokens) are not stacked over time: each holds its latest value."""
        fresh = self.loop.fresh.to(next(iter(obs.values())).device) if obs else None
        for key, x in obs.items():
            if key in context_keys:
                self.history[key] = x
                continue
            if key not in self.history:
                self.history[key] = x.unsqueeze(1).repeat(1, self.n_obs, *([1] * (x.ndim - 1)))
                continue
            h = torch.cat([self.history[key][:, 1:], x.unsqueeze(1)], dim=1)
            if fresh.any():
                h[fresh] = x[fresh].unsqueeze(1).expand_as(h[fresh])
            self.history[key] = h
        self.loop.fresh[:] = False

    def keep(self, records: list[StepRecord], max_records: int) -> None:
        """Add this step's records; past ``max_records`` drop the oldest (warned once per rollout), so a
        deployment that never resets stays bounded."""
        self.records.extend(records)
        if (extra := len(self.records) - max_records) > 0:
            if not self.records_dropped:
                logging.getLogger("lerobot_policy_bgr.bgr.modeling_bgr").warning(
                    "bgr: more than %d step records in this rollout; dropping the oldest from policy.telemetry "
                    "(--policy.telemetry_path keeps them all)",
                    max_records,
                )
            del self.records[:extra]
            self.records_dropped += extra


class TelemetryFile:
    """``--policy.telemetry_path``: one JSON line per env and control step, with the episode index."""

    def __init__(self, path: str) -> None:
        self.path = Path(path)
        self._file = None

    def write(self, records: list[StepRecord], episode: int) -> None:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a")
        for rec in records:
            self._file.write(json.dumps({"episode": episode, **rec.to_dict()}) + "\n")
        self._file.flush()


def check_inputs(config, base_config, value_config, batch: dict[str, Tensor]) -> None:
    """The observation keys the base, the value head and the action space read are all in ``batch``, else a
    message naming the missing ones (a bare KeyError at the first step otherwise)."""
    needed = {*base_config.input_features, *value_config.value_state_keys, *value_config.value_image_keys,
              config.action_space.state_key}  # fmt: skip
    missing = sorted(needed - set(batch))
    if not missing:
        return
    why = ""
    if OBS_ENV_STATE in missing:
        why = (
            f" ({OBS_ENV_STATE} is a simulator's privileged object state: a policy that reads it runs in "
            "simulation only; for a robot, train the base and the value head on cameras and proprio, e.g. "
            "demos collected with --obs-type pixels_state)"
        )
    raise ValueError(
        f"bgr's sub-policies read {missing}, which the robot or env does not give{why}; it gives "
        f"{sorted(k for k in batch if k.startswith(OBS_PREFIX))}"
    )
