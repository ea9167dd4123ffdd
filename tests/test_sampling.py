"""Encode once, denoise N times (``lerobot_policy_bgr.bgr.sampling``): the same chunks as repeating each env's
observation N times, with each observation encoded once."""

import numpy as np
import pytest
import torch
from point_policies import REPO, make_bgr, make_checkpoint, point_value_config, tiny_diffusion_config

from lerobot_bgr_envs.point import PointGoalsEnv, PointGoalsExpert
from lerobot_bgr_envs.recording import record_demos
from lerobot_policy_bgr.bgr.samplers import SAMPLERS, DiffusionSampler, sampler_for
from lerobot_policy_bgr.bgr.sampling import generate_candidates, generate_chunks


@pytest.fixture(scope="module", params=["state", "pixels_state"])
def policy(request, tmp_path_factory):
    """A bgr policy over an untrained point base that reads the state, or also a 32x32 camera."""
    tmp = tmp_path_factory.mktemp(request.param)
    record_demos(
        lambda: PointGoalsEnv(obs_type=request.param, image_size=32), PointGoalsExpert, tmp / "demos", REPO,
        range(4), use_videos=False,
    )  # fmt: skip
    base = make_checkpoint(tiny_diffusion_config(), tmp / "demos", tmp / "base")
    value = make_checkpoint(point_value_config(), tmp / "demos", tmp / "value")
    policy, pre, _ = make_bgr(base, value, env_kwargs={"obs_type": request.param, "image_size": 32})
    rng = np.random.default_rng(0)
    env = PointGoalsEnv(obs_type=request.param, image_size=32)
    batch = {
        "observation.state": torch.from_numpy(rng.uniform(-0.5, 0.5, (3, 2)).astype(np.float32)),
        "observation.environment_state": torch.from_numpy(np.repeat(env.goals.flatten()[None], 3, 0)),
    }
    if request.param == "pixels_state":
        batch["observation.images.top"] = torch.rand(3, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    for _ in range(3):  # a history of distinct frames
        policy.select_action(pre(dict(batch)))
        batch["observation.state"] = batch["observation.state"] + 0.05
    return policy


def test_the_split_sampler_equals_repeated_rows(policy):
    assert isinstance(policy.sampler, DiffusionSampler)
    history, sampler = policy._state.history, policy.sampler
    env_ids, counts = torch.tensor([2, 0, 1]), torch.tensor([3, 1, 10])
    noise = torch.randn(14, policy.base.config.horizon, 2, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        fast = generate_chunks(sampler, history, env_ids, counts, noise, encode_once=True)
        slow = generate_chunks(sampler, history, env_ids, counts, noise, encode_once=False)
        # and what one call per env gives
        single = torch.cat(
            [
                generate_chunks(sampler, history, e[None], c[None], n, encode_once=False)
                for e, c, n in zip(env_ids, counts, noise.split(counts.tolist()), strict=True)
            ]
        )
    assert fast.shape == (14, policy.base.config.n_action_steps, 2)
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(fast, single, atol=1e-5, rtol=1e-4)
    assert not torch.allclose(fast[4], fast[5])  # env 1's candidates differ (their noise does)


def test_each_observation_is_encoded_once_per_env(policy):
    calls = []
    model = policy.base.diffusion
    real = model._prepare_global_conditioning

    def counting(batch):
        calls.append(batch["observation.state"].shape[0])
        return real(batch)

    model._prepare_global_conditioning = counting
    try:
        with torch.no_grad():
            generate_chunks(policy.sampler, policy._state.history, torch.tensor([0, 2]), torch.tensor([10, 10]))
            policy.config.encode_once = False
            policy.sample_chunks(torch.tensor([0, 2]), torch.tensor([10, 10]))
    finally:
        policy.config.encode_once = True
        del model._prepare_global_conditioning
    assert calls == [2, 20]  # 2 envs' histories encoded, against 20 repeated rows


def test_the_adapter_refuses_a_lerobot_without_the_internals_it_calls_and_other_types_are_named(policy):
    """No silent fallback: a diffusion policy whose model lost a method the adapter calls is refused when the
    adapter is built (a LeRobot upgrade fails loudly, not slowly); a policy type without an adapter is refused
    naming what a base must provide."""
    assert set(DiffusionSampler.INTERNALS) <= set(dir(policy.base.diffusion))  # pinned: LeRobot 0.6.1 has them
    model = policy.base.diffusion
    real = type(model)._prepare_global_conditioning
    try:
        del type(model)._prepare_global_conditioning
        with pytest.raises(RuntimeError, match="lacks \\['_prepare_global_conditioning'\\]"):
            DiffusionSampler(policy.base)
    finally:
        type(model)._prepare_global_conditioning = real

    class ACTLike:
        class config:
            type = "act"

    with pytest.raises(ValueError, match="cannot wrap a 'act' base: it needs a policy that samples action chunks"):
        sampler_for(ACTLike())
    assert "diffusion" in SAMPLERS


def test_the_paper_path_is_still_available(policy):
    """``--policy.encode_once=false`` samples the repeated rows; both settings give the same chunks."""
    noise = torch.randn(6, policy.base.config.horizon, 2, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        fast = policy.sample_chunks(torch.tensor([0, 1]), torch.tensor([3, 3]), noise=noise)
        policy.config.encode_once = False
        try:
            slow = policy.sample_chunks(torch.tensor([0, 1]), torch.tensor([3, 3]), noise=noise)
        finally:
            policy.config.encode_once = True
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-4)


def test_candidates_can_be_denoised_in_fewer_steps_and_single_chunks_keep_the_bases(policy):
    """``candidate_steps``: the rows of envs drawing several chunks run that many UNet passes, an env drawing one
    keeps the base's; each part equals what a whole call at its own step count gives (same noise)."""
    history, sampler = policy._state.history, policy.sampler
    base = policy.base
    own = base.diffusion.num_inference_steps
    env_ids, counts = torch.tensor([2, 0, 1]), torch.tensor([3, 1, 4])
    noise = torch.randn(8, base.config.horizon, 2, generator=torch.Generator().manual_seed(2))
    calls = []
    unet_forward = base.diffusion.unet.forward
    base.diffusion.unet.forward = lambda x, *a, **k: calls.append(x.shape[0]) or unet_forward(x, *a, **k)
    try:
        with torch.no_grad():
            mixed = generate_candidates(sampler, history, env_ids, counts, noise, candidate_steps=3)
            assert sorted(calls) == sorted([1] * own + [7] * 3)  # env 0 alone at the base's steps, 3 + 4 rows at 3
            assert base.diffusion.num_inference_steps == own  # restored
            fewer = generate_chunks(sampler, history, env_ids, counts, noise, steps=3)
            full = generate_chunks(sampler, history, env_ids, counts, noise)
            unchanged = generate_candidates(sampler, history, env_ids, counts, noise, candidate_steps=None)
            reference = generate_chunks(sampler, history, env_ids, counts, noise, encode_once=False, steps=3)
            assert base.diffusion.num_inference_steps == own
    finally:
        base.diffusion.unet.forward = unet_forward
    many = torch.tensor([True] * 3 + [False] + [True] * 4)
    torch.testing.assert_close(mixed[many], fewer[many], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(mixed[~many], full[~many], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(unchanged, full, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(reference, fewer, atol=1e-5, rtol=1e-4)  # the public sampler at 3 steps agrees
    assert not torch.allclose(fewer[many], full[many], atol=1e-3)  # fewer steps do change the candidates


def test_candidate_steps_beyond_the_training_timesteps_are_refused(policy):
    with pytest.raises(ValueError, match=r"candidate_num_inference_steps=1000 exceeds the base's 100 training"):
        make_bgr(policy.config.base_policy_path, policy.config.value_policy_path, candidate_num_inference_steps=1000)
    with pytest.raises(ValueError, match=r"--policy.candidate_num_inference_steps must be >= 1, got 0"):
        make_bgr(policy.config.base_policy_path, policy.config.value_policy_path, candidate_num_inference_steps=0)
