"""Drawing N candidate chunks per env from a base policy: encode each observation once (any sampler adapter).

BGR samples N chunks for an env that has failed before (Algorithm 1, line 3). All N share the env's observation
history, so the base's observation encoding — for a camera policy a ResNet pass per camera and history frame,
usually the dearer half of a sample — is the same for each of them. Only the initial noise and the denoising loop
differ. :func:`generate_chunks` therefore encodes once per env through the base's
:class:`~lerobot_policy_bgr.bgr.sampler_base.ChunkSampler` and draws the env's N rows from that encoding; with the same
noise the chunks equal those of repeating the observation N times (eval mode has no random crop or dropout;
``tests/test_sampling.py``).

``candidate_steps`` (``--policy.candidate_num_inference_steps``, beyond the paper, off by default) denoises the
chunks of an env that draws N > 1 candidates in fewer steps than the base's own sampler: on a CPU the N-row
denoising loop is most of what skew costs, and a sampler with fewer steps is the standard way to trade a little
sample quality for time. An env drawing one chunk keeps the base's steps (it is the base policy then).

:class:`NoiseStreams` (``evaluate(..., common_noise=True)``, the benchmark tools' ``--common-noise``) gives each
env of a rollout its own seeded noise stream, for comparisons between methods on common random numbers.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_policy_bgr.bgr.sampler_base import ChunkSampler


def generate_chunks(
    sampler: ChunkSampler,
    history: dict[str, Tensor],
    env_ids: Tensor,
    counts: Tensor,
    noise: Tensor | None = None,
    encode_once: bool = True,
    steps: int | None = None,
) -> Tensor:
    """``counts[i]`` normalised chunks for env ``env_ids[i]`` in one denoising call: ``[sum(counts), T, A]``.

    ``history[key]`` is ``[num_envs, n_obs_steps, ...]`` (normalised base inputs); ``noise`` fixes the initial
    noise (``[sum(counts), *sampler.noise_shape]``); ``steps`` the sampler's steps (None: the base's).
    ``encode_once=False`` repeats each env's history ``counts[i]`` times through the policy's own sampler — the
    reference the split must equal.
    """
    env_ids, counts = env_ids.long(), counts.long()
    if not encode_once:
        return sampler.reference(history, torch.repeat_interleave(env_ids, counts), noise, steps)
    return sampler.draw(sampler.encode(history, env_ids), counts, noise, steps)


def generate_candidates(
    sampler: ChunkSampler,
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
    many = counts > 1  # the step loop's decision (BGRStepLoop.num_candidates): these envs draw N candidates
    if candidate_steps is None or not many.any():
        return generate_chunks(sampler, history, env_ids, counts, noise, encode_once)
    if many.all():
        return generate_chunks(sampler, history, env_ids, counts, noise, encode_once, candidate_steps)
    row_many = torch.repeat_interleave(many, counts)  # which output rows belong to a multi-candidate env
    parts = {}
    for flag, steps in ((False, None), (True, candidate_steps)):
        sel, rows = many == flag, row_many == flag
        part_noise = None if noise is None else noise[rows]
        parts[flag] = generate_chunks(sampler, history, env_ids[sel], counts[sel], part_noise, encode_once, steps)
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
    paired test compares what the methods do, not their noise. Exact only where the sampler's chunk is a function
    of its initial noise (:attr:`ChunkSampler.deterministic`: DDIM; DDPM adds noise from the global generator at
    every step, so it is refused)."""

    def __init__(self, sampler: ChunkSampler, seeds) -> None:
        if not sampler.deterministic:
            raise ValueError(
                f"common noise needs a base whose sampler is deterministic given its initial noise (diffusion: "
                f"--policy.noise_scheduler_type=DDIM); this {sampler.policy_type} base's "
                f"noise_scheduler_type={getattr(sampler.config, 'noise_scheduler_type', None)!r} draws from torch's "
                f"global generator at every step"
            )
        self.generators = [torch.Generator().manual_seed(int(s)) for s in seeds]
        self.shape = sampler.noise_shape

    def draw(self, env_ids: Tensor, counts: Tensor) -> Tensor:
        """``[sum(counts), *shape]``: ``counts[i]`` initial noises for env ``env_ids[i]``, from its stream."""
        ids = env_ids.tolist()
        if any(not 0 <= e < len(self.generators) for e in ids):
            raise ValueError(f"noise streams were seeded for {len(self.generators)} envs, asked for env {ids}")
        pairs = zip(ids, counts.tolist(), strict=True)
        return torch.cat([torch.randn((c, *self.shape), generator=self.generators[e]) for e, c in pairs])
