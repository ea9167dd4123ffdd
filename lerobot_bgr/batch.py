"""Env indices of a vectorised rollout: every per-env part of the core takes ``env_ids`` the same way."""

from __future__ import annotations

import torch
from torch import Tensor


def env_index(env_ids, num_envs: int, device) -> Tensor:
    """``env_ids`` (None = all, a bool mask or indices) as checked indices into ``num_envs`` envs."""
    if env_ids is None:
        return torch.arange(num_envs, device=device)
    ids = torch.as_tensor(env_ids, device=device)
    if ids.dtype == torch.bool:
        if ids.shape != (num_envs,):
            raise ValueError(f"boolean env mask must have shape ({num_envs},), got {tuple(ids.shape)}")
        return ids.nonzero().flatten()
    ids = ids.long().flatten()
    if ids.numel() and (ids.min() < 0 or ids.max() >= num_envs):
        raise ValueError(f"env ids must lie in [0, {num_envs}), got {ids.tolist()}")
    return ids
