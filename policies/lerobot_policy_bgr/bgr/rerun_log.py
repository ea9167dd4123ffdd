"""Live view of one env of a BGR rollout in rerun: cameras, value distribution, the progress test,
triggers and recoveries, candidate chunks and the chosen one, avoidance points.

It reads what :class:`lerobot_bgr.step_loop.BGRStepLoop` decided (its :class:`StepOutput` and memory), so
the picture is of the same loop that acts.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import torch

from lerobot_bgr.step_loop import BGRStepLoop, StepOutput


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

    def log_step(self, loop: BGRStepLoop, out: StepOutput, batch: dict, probs, image_keys: list[str]) -> None:
        e = self.env
        if e >= len(out.records):
            return
        rr.set_time("step", sequence=self.step)
        self.step += 1
        rec = out.records[e]
        for key in image_keys:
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
        if rec.recovery_outcome:
            rr.log(f"env{e}/events", rr.TextLog(f"recovery ended at step {rec.step}: {rec.recovery_outcome}"))
        if out.points is not None and bool(out.sampled[e]):
            before = int(out.sampled[:e].sum())  # rows are grouped per sampling env, in env order
            start = int(out.counts[:before].sum())
            cands = out.points[start : start + int(out.counts[before])]
            rr.log(f"env{e}/world/candidates", rr.LineStrips3D(_as3d(cands).numpy(), colors=[150, 150, 150]))
            c = int(out.chosen[e])
            if c >= 0:
                rr.log(f"env{e}/world/chosen", rr.LineStrips3D(_as3d(cands[c : c + 1]).numpy(), colors=[30, 120, 255]))
        pts = loop.controller.memory.env_points(e) * loop.skew_scale  # memory holds scaled points
        if len(pts):
            rr.log(f"env{e}/world/avoid", rr.Points3D(_as3d(pts).numpy(), colors=[255, 0, 0], radii=0.01))


def _as3d(x: torch.Tensor) -> torch.Tensor:
    """Pad planar points with z = 0 so 2-D robots show in the same 3-D view; joint-space points show their
    first three joints."""
    if x.shape[-1] >= 3:
        return x[..., :3]
    return torch.cat([x, torch.zeros(*x.shape[:-1], 3 - x.shape[-1])], dim=-1)
