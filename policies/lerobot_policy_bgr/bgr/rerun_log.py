"""Live view of one env of a BGR rollout in rerun: cameras, value distribution, the progress test,
triggers and recoveries, candidate chunks and the chosen one, avoidance points."""

from __future__ import annotations

import numpy as np
import rerun as rr
import torch


class RerunLogger:
    def __init__(self, target: str, env: int = 0) -> None:
        rr.init("lerobot_bgr", spawn=target == "spawn")
        if target.startswith("save:"):
            rr.save(target.removeprefix("save:"))
        elif target.startswith("connect:"):
            rr.connect_grpc(target.removeprefix("connect:"))
        elif target != "spawn":
            raise ValueError(f"rerun must be 'spawn', 'save:<file.rrd>' or 'connect:<url>', got {target!r}")
        self.env = env
        self.step = 0

    def log_step(self, policy, batch, probs, records, chunks, need) -> None:
        e, cfg = self.env, policy.config
        if e >= len(records):
            return
        rr.set_time("step", sequence=self.step)
        self.step += 1
        rec = records[e]
        for key in policy.value.config.value_image_keys + list(policy.base.config.image_features):
            if key in batch:
                img = batch[key][e].detach().float().cpu()
                rr.log(f"env{e}/camera/{key}", rr.Image((img.permute(1, 2, 0).clamp(0, 1) * 255).byte().numpy()))
        if probs is not None:
            rr.log(f"env{e}/value/distribution", rr.BarChart(probs[e].numpy()))
        for name, v in (
            ("upper_bound", rec.delta_upper_bound),
            ("threshold", rec.threshold),
            ("value_mean", rec.value_mean),
        ):
            if np.isfinite(v):
                rr.log(f"env{e}/progress/{name}", rr.Scalars(v))
        rr.log(f"env{e}/progress/recovering", rr.Scalars(float(rec.recovering)))
        if rec.triggered:
            rr.log(f"env{e}/events", rr.TextLog(f"trigger at step {rec.step}: recover, failure #{rec.num_avoid}"))
        dims = list(cfg.skew_action_dims)
        if chunks is not None and bool(need[e]):
            before = int(need[:e].sum())  # rows of chunks are grouped per env in order
            counts = policy.controller.num_samples_for(need.nonzero().flatten(), cfg.num_samples)
            start = int(counts[:before].sum())
            cands = chunks[start : start + int(counts[before])][..., dims]
            rr.log(f"env{e}/world/candidates", rr.LineStrips3D(_as3d(cands).numpy(), colors=[150, 150, 150]))
            if rec.chosen_candidate >= 0:
                rr.log(
                    f"env{e}/world/chosen",
                    rr.LineStrips3D(
                        _as3d(cands[rec.chosen_candidate : rec.chosen_candidate + 1]).numpy(), colors=[30, 120, 255]
                    ),
                )
        pts = policy.controller.memory.env_points(e)
        if len(pts):
            rr.log(f"env{e}/world/avoid", rr.Points3D(_as3d(pts).numpy(), colors=[255, 0, 0], radii=0.01))


def _as3d(x: torch.Tensor) -> torch.Tensor:
    """Pad planar points with z = 0 so 2-D robots show in the same 3-D view."""
    if x.shape[-1] >= 3:
        return x[..., :3]
    return torch.cat([x, torch.zeros(*x.shape[:-1], 3 - x.shape[-1])], dim=-1)
