"""Rotation-vector (axis-angle) interpolation for recovery motions; quaternions are (w, x, y, z)."""

from __future__ import annotations

import torch
from torch import Tensor

_EPS = 1e-8


def rotvec_to_quat(rotvec: Tensor) -> Tensor:
    angle = rotvec.norm(dim=-1, keepdim=True)
    half = angle / 2
    # sin(half)/angle -> 1/2 as angle -> 0
    scale = torch.where(angle > _EPS, torch.sin(half) / angle.clamp_min(_EPS), 0.5 - angle**2 / 48)
    return torch.cat([torch.cos(half), rotvec * scale], dim=-1)


def quat_to_rotvec(quat: Tensor) -> Tensor:
    quat = torch.where(quat[..., :1] < 0, -quat, quat)  # shortest representation
    w, xyz = quat[..., :1].clamp(-1, 1), quat[..., 1:]
    sin_half = xyz.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(sin_half, w)
    scale = torch.where(sin_half > _EPS, angle / sin_half.clamp_min(_EPS), 2.0 + sin_half**2 / 3)
    return xyz * scale


def quat_slerp(q0: Tensor, q1: Tensor, frac: Tensor) -> Tensor:
    """Spherical interpolation; ``frac`` broadcasts against the leading dims (shape ``[..., 1]``)."""
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    sin_theta = torch.sin(theta)
    near = sin_theta < 1e-6
    w0 = torch.where(near, 1 - frac, torch.sin((1 - frac) * theta) / sin_theta.clamp_min(1e-6))
    w1 = torch.where(near, frac, torch.sin(frac * theta) / sin_theta.clamp_min(1e-6))
    out = w0 * q0 + w1 * q1
    return out / out.norm(dim=-1, keepdim=True)
