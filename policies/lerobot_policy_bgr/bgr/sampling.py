"""Drawing N candidate chunks per env from a LeRobot diffusion policy: encode each observation once.

BGR samples N chunks for an env that has failed before (Algorithm 1, line 3). All N share the env's observation
history, so the base's observation encoding — for a camera policy a ResNet pass per camera and history frame,
usually the dearer half of a sample — is the same for each of them. Only the initial noise and the denoising loop
differ. :func:`generate_chunks` therefore computes the global conditioning once per env and repeats it to the
env's N rows; with the same noise the chunks equal those of repeating the observation N times (eval mode has no
random crop or dropout; ``tests/test_sampling.py``).

``candidate_steps`` (``--policy.candidate_num_inference_steps``, beyond the paper, off by default) denoises the
chunks of an env that draws N > 1 candidates in fewer steps than the base's own sampler: on a CPU the N-row
denoising loop is most of what skew costs, and a DDIM sampler with fewer steps is the standard way to trade a
little sample quality for time. An env drawing one chunk keeps the base's steps (it is the base policy then).

:class:`NoiseStreams` (``evaluate(..., common_noise=True)``, the benchmark tools' ``--common-noise``) gives each
env of a rollout its own seeded noise stream, for comparisons between methods on common random numbers.

It relies on two methods of LeRobot 0.6.1's ``DiffusionModel`` (``_prepare_global_conditioning`` and
``conditional_sample``, the two halves of its ``generate_actions``); a base without them (another LeRobot
version, another diffusion-style policy) is sampled through its public ``predict_action_chunk`` on repeated rows.
"""

from __future__ import annotations

from contextlib import contextmanager

import torch
from lerobot.utils.constants import OBS_IMAGES
from torch import Tensor


def splits_encoding(base) -> bool:
    """Whether ``base`` exposes the two halves of LeRobot's diffusion sampler that encode-once needs."""
    model = getattr(base, "diffusion", None)
    return callable(getattr(model, "_prepare_global_conditioning", None)) and callable(
        getattr(model, "conditional_sample", None)
    )


def _as_model_batch(base, cond: dict[str, Tensor]) -> dict[str, Tensor]:
    """What ``DiffusionPolicy.predict_action_chunk`` hands its model for a batch of observation histories."""
    batch = dict(cond)
    if base.config.image_features:
        batch[OBS_IMAGES] = torch.stack([batch[key] for key in base.config.image_features], dim=-4)
    return batch


def generate_chunks(
    base,
    history: dict[str, Tensor],
    env_ids: Tensor,
    counts: Tensor,
    noise: Tensor | None = None,
    encode_once: bool = True,
) -> Tensor:
    """``counts[i]`` normalised chunks for env ``env_ids[i]`` in one denoising call: ``[sum(counts), T, A]``.

    ``history[key]`` is ``[num_envs, n_obs_steps, ...]`` (normalised base inputs); ``noise`` fixes the initial
    noise (``[sum(counts), horizon, A]``). ``encode_once=False`` repeats each env's history ``counts[i]`` times
    and samples through ``predict_action_chunk`` — the reference the fast path must equal.
    """
    env_ids = env_ids.long()
    counts = counts.long()
    if not encode_once or not splits_encoding(base):
        rows = torch.repeat_interleave(env_ids, counts)
        return base.predict_action_chunk({k: h[rows.to(h.device)] for k, h in history.items()}, noise=noise)
    model = base.diffusion
    cond = {k: h[env_ids.to(h.device)] for k, h in history.items()}
    global_cond = model._prepare_global_conditioning(_as_model_batch(base, cond))  # [num listed envs, D]
    global_cond = torch.repeat_interleave(global_cond, counts.to(global_cond.device), dim=0)
    sample = model.conditional_sample(int(counts.sum()), global_cond=global_cond, noise=noise)
    start = base.config.n_obs_steps - 1
    return sample[:, start : start + base.config.n_action_steps]


@contextmanager
def inference_steps(base, steps: int | None):
    """Run ``base``'s diffusion sampler with ``steps`` denoising steps inside the block (None: its own)."""
    model = base.diffusion
    own = model.num_inference_steps
    if steps is not None:
        model.num_inference_steps = steps
    try:
        yield
    finally:
        model.num_inference_steps = own


def generate_candidates(
    base,
    history: dict[str, Tensor],
    env_ids: Tensor,
    counts: Tensor,
    noise: Tensor | None = None,
    encode_once: bool = True,
    candidate_steps: int | None = None,
) -> Tensor:
    """:func:`generate_chunks`, with the rows of envs drawing more than one chunk denoised in
    ``candidate_steps`` steps (None: every row in the base's own): two calls, rows back in their order."""
    counts = counts.long()
    many = counts > 1
    if candidate_steps is None or not many.any():
        return generate_chunks(base, history, env_ids, counts, noise, encode_once)
    if many.all():
        with inference_steps(base, candidate_steps):
            return generate_chunks(base, history, env_ids, counts, noise, encode_once)
    row_many = torch.repeat_interleave(many, counts)  # which output rows belong to a multi-candidate env
    parts = {}
    for flag, steps in ((False, None), (True, candidate_steps)):
        sel = many == flag
        rows = row_many == flag
        with inference_steps(base, steps):
            parts[flag] = generate_chunks(
                base, history, env_ids[sel], counts[sel], None if noise is None else noise[rows], encode_once
            )
    out = parts[True].new_empty((int(counts.sum()), *parts[True].shape[1:]))
    out[row_many.to(out.device)] = parts[True]
    out[~row_many.to(out.device)] = parts[False]
    return out


class NoiseStreams:
    """Common random numbers for matched comparisons: one seeded noise stream per env of a rollout.

    By default every chunk's initial noise comes from torch's global generator, in the order of the batch's rows,
    so an env's chunks depend on how many chunks the other envs of its batch drew (a bgr env that has failed
    draws N) -- two methods run on the same start states then differ by noise as well as by method, before
    either has done anything different. With streams, env ``i`` draws from its own generator seeded by
    ``seeds[i]`` (its episode's seed): its chunks depend on that seed and its own draws only, so two methods on
    one start state act identically until they first draw differently (bgr: after its first trigger), and a
    paired test compares what the methods do, not their noise. Exact for a deterministic denoising loop only
    (DDIM: LeRobot's ``conditional_sample`` adds no noise after the first); DDPM adds noise from the global
    generator at every step, so it is refused, as is a base whose sampler cannot be handed the noise."""

    def __init__(self, base, seeds) -> None:
        scheduler = getattr(base.config, "noise_scheduler_type", None)
        if not splits_encoding(base) or scheduler != "DDIM":
            raise ValueError(
                f"common noise needs a LeRobot diffusion base with the deterministic DDIM sampler "
                f"(--policy.noise_scheduler_type=DDIM); this base is {type(base).__name__} with "
                f"noise_scheduler_type={scheduler!r}, whose denoising draws from torch's global generator"
            )
        self.generators = [torch.Generator().manual_seed(int(s)) for s in seeds]
        self.shape = (base.config.horizon, base.config.action_feature.shape[0])

    def draw(self, env_ids: Tensor, counts: Tensor) -> Tensor:
        """``[sum(counts), horizon, A]``: ``counts[i]`` initial noises for env ``env_ids[i]``, from its stream."""
        ids = env_ids.tolist()
        if any(not 0 <= e < len(self.generators) for e in ids):
            raise ValueError(f"noise streams were seeded for {len(self.generators)} envs, asked for env {ids}")
        pairs = zip(ids, counts.tolist(), strict=True)
        return torch.cat([torch.randn((c, *self.shape), generator=self.generators[e]) for e, c in pairs])
