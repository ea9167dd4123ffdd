"""Encode once, denoise N times (``lerobot_policy_bgr.bgr.sampling``): the same chunks as repeating each env's
observation N times, with each observation encoded once -- for every base type bgr wraps (``diffusion``, and
``multi_task_dit`` with both of its objectives), through one sampler seam."""

import numpy as np
import pytest
import torch
from point_policies import REPO, make_bgr, make_checkpoint, point_value_config, tiny_diffusion_config
from tiny_clip import offline_clip

from lerobot_bgr_envs.point import PointGoalsEnv, PointGoalsExpert
from lerobot_bgr_envs.recording import record_demos
from lerobot_bgr_tools.small_models import tiny_multi_task_dit_config
from lerobot_policy_bgr.bgr.samplers import SAMPLERS, MultiTaskDiTSampler, sampler_for
from lerobot_policy_bgr.bgr.sampling import generate_candidates, generate_chunks

# (base type[:objective], observations); a multi_task_dit base is trained a few steps, since its adaptive layer
# norms start at zero (the chunk would not depend on the conditioning at all)
BASES = [
    ("diffusion", "state"),
    ("diffusion", "pixels_state"),
    ("multi_task_dit:diffusion", "pixels_state"),
    ("multi_task_dit:flow_matching", "pixels_state"),
]
TASK = "reach the goal"


def base_config(kind: str, clip: str | None):
    if kind == "diffusion":
        return tiny_diffusion_config(), 0
    return tiny_multi_task_dit_config(clip, objective=kind.split(":")[1]), 20


def encoder_of(policy):
    """(object, method name) of the base's observation encoder: what encode-once calls once per env."""
    if policy.base.config.type == "diffusion":
        return policy.base.diffusion, "_prepare_global_conditioning"
    return policy.base.observation_encoder, "encode"


def denoiser_of(policy):
    """The network each sampler step evaluates (the U-Net, or the transformer's noise / velocity predictor)."""
    return policy.base.diffusion.unet if policy.base.config.type == "diffusion" else policy.base.noise_predictor


def own_steps(policy) -> int:
    sampler = policy.sampler
    owner = policy.base.diffusion if policy.base.config.type == "diffusion" else policy.base.objective
    if policy.base.config.type == "multi_task_dit" and policy.base.config.objective == "flow_matching":
        owner = policy.base.config
    return getattr(owner, sampler.steps_field(policy.base.config))


def point_batch(obs: str, task: str = TASK) -> dict:
    rng = np.random.default_rng(0)
    env = PointGoalsEnv(obs_type=obs, image_size=32)
    batch = {
        "observation.state": torch.from_numpy(rng.uniform(-0.5, 0.5, (3, 2)).astype(np.float32)),
        "observation.environment_state": torch.from_numpy(np.repeat(env.goals.flatten()[None], 3, 0)),
        "task": [task] * 3,
    }
    if obs == "pixels_state":
        batch["observation.images.top"] = torch.rand(3, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    return batch


@pytest.fixture(scope="module", params=BASES, ids=lambda p: f"{p[0]}-{p[1]}")
def policy(request, tmp_path_factory):
    """A bgr policy over a point base that reads the state, or also a 32x32 camera, with a 3-frame history."""
    kind, obs = request.param
    tmp = tmp_path_factory.mktemp(kind.replace(":", "_") + obs)
    with offline_clip(tmp_path_factory.getbasetemp()) if kind != "diffusion" else _nothing() as clip:
        record_demos(
            lambda: PointGoalsEnv(obs_type=obs, image_size=32), PointGoalsExpert, tmp / "demos", REPO, range(4),
            use_videos=False,
        )  # fmt: skip
        cfg, steps = base_config(kind, clip)
        base = make_checkpoint(cfg, tmp / "demos", tmp / "base", steps=steps, batch_size=16)
        value = make_checkpoint(point_value_config(), tmp / "demos", tmp / "value")
        policy, pre, _ = make_bgr(base, value, env_kwargs={"obs_type": obs, "image_size": 32})
        policy._pre, policy._obs = pre, obs  # for the tests that feed it more observations
        batch = point_batch(obs)
        for _ in range(3):  # a history of distinct frames
            policy.select_action(pre(dict(batch)))
            batch["observation.state"] = batch["observation.state"] + 0.05
        yield policy


class _nothing:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


def test_the_split_sampler_equals_repeated_rows(policy):
    assert type(policy.sampler) is SAMPLERS[policy.base.config.type]
    history, sampler = policy._state.history, policy.sampler
    env_ids, counts = torch.tensor([2, 0, 1]), torch.tensor([3, 1, 10])
    noise = torch.randn(14, *sampler.noise_shape, generator=torch.Generator().manual_seed(1))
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


def test_the_split_sampler_equals_lerobots_own_sampler(policy):
    """Pinned to LeRobot: with noise from torch's global generator in the same state, the adapter's encode + draw
    (its own loop, for multi_task_dit) gives what the policy's own sampler gives on the repeated rows."""
    history, sampler = policy._state.history, policy.sampler
    env_ids, counts = torch.tensor([1, 2]), torch.tensor([2, 3])
    with torch.no_grad():
        torch.manual_seed(5)
        own = sampler.reference(history, torch.repeat_interleave(env_ids, counts))
        torch.manual_seed(5)
        noise = torch.randn(5, *sampler.noise_shape)
        split = sampler.draw(sampler.encode(history, env_ids), counts, noise)
    torch.testing.assert_close(split, own, atol=1e-5, rtol=1e-4)


def test_each_observation_is_encoded_once_per_env(policy):
    calls = []
    model, name = encoder_of(policy)
    real = getattr(model, name)

    def counting(batch):
        calls.append(batch["observation.state"].shape[0])
        return real(batch)

    setattr(model, name, counting)
    try:
        with torch.no_grad():
            generate_chunks(policy.sampler, policy._state.history, torch.tensor([0, 2]), torch.tensor([10, 10]))
            policy.config.encode_once = False
            policy.sample_chunks(torch.tensor([0, 2]), torch.tensor([10, 10]))
    finally:
        policy.config.encode_once = True
        delattr(model, name)
    assert calls == [2, 20]  # 2 envs' histories encoded, against 20 repeated rows


# per adapter: (the object holding an internal it calls, that internal's name, the refusal's words)
LOST_INTERNAL = {
    "diffusion": lambda p: (type(p.base.diffusion), "_prepare_global_conditioning", "lacks \\['_prepare_global"),
    "multi_task_dit:diffusion": lambda p: (type(p.base), "_prepare_batch", "lacks: \\['_prepare_batch'\\]"),
    "multi_task_dit:flow_matching": lambda p: (
        type(p.base.objective),
        "_euler_integrate",
        "lacks: \\['objective._euler_integrate'\\]",
    ),
}


def kind_of(policy) -> str:
    cfg = policy.base.config
    return cfg.type if cfg.type == "diffusion" else f"{cfg.type}:{cfg.objective}"


def test_the_adapter_refuses_a_lerobot_without_the_internals_it_calls_and_other_types_are_named(policy):
    """No silent fallback: a base whose LeRobot class lost a method the adapter calls is refused when the
    adapter is built (a LeRobot upgrade fails loudly, not slowly); a policy type without an adapter is refused
    naming what a base must provide."""
    sampler_for(policy.base)  # pinned: LeRobot 0.6.1 has every internal each adapter calls
    owner, name, words = LOST_INTERNAL[kind_of(policy)](policy)
    real = owner.__dict__[name]
    try:
        delattr(owner, name)
        with pytest.raises(RuntimeError, match=words):
            type(policy.sampler)(policy.base)
    finally:
        setattr(owner, name, real)

    class ACTLike:
        class config:
            type = "act"

    with pytest.raises(ValueError, match="cannot wrap a 'act' base: it needs a policy that samples action chunks"):
        sampler_for(ACTLike())
    assert "diffusion" in SAMPLERS


def test_the_paper_path_is_still_available(policy):
    """``--policy.encode_once=false`` samples the repeated rows; both settings give the same chunks."""
    noise = torch.randn(6, *policy.sampler.noise_shape, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        fast = policy.sample_chunks(torch.tensor([0, 1]), torch.tensor([3, 3]), noise=noise)
        policy.config.encode_once = False
        try:
            slow = policy.sample_chunks(torch.tensor([0, 1]), torch.tensor([3, 3]), noise=noise)
        finally:
            policy.config.encode_once = True
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-4)


def test_candidates_can_be_denoised_in_fewer_steps_and_single_chunks_keep_the_bases(policy):
    """``candidate_steps``: the rows of envs drawing several chunks run that many denoiser passes, an env drawing
    one keeps the base's; each part equals what a whole call at its own step count gives (same noise), and the
    base's own setting is restored after each call."""
    history, sampler = policy._state.history, policy.sampler
    own = own_steps(policy)
    env_ids, counts = torch.tensor([2, 0, 1]), torch.tensor([3, 1, 4])
    noise = torch.randn(8, *sampler.noise_shape, generator=torch.Generator().manual_seed(2))
    calls = []
    net = denoiser_of(policy)
    forward = net.forward
    net.forward = lambda x, *a, **k: calls.append(x.shape[0]) or forward(x, *a, **k)
    try:
        with torch.no_grad():
            mixed = generate_candidates(sampler, history, env_ids, counts, noise, candidate_steps=3)
            assert sorted(calls) == sorted([1] * own + [7] * 3)  # env 0 alone at the base's steps, 3 + 4 rows at 3
            assert own_steps(policy) == own  # restored
            fewer = generate_chunks(sampler, history, env_ids, counts, noise, steps=3)
            full = generate_chunks(sampler, history, env_ids, counts, noise)
            unchanged = generate_candidates(sampler, history, env_ids, counts, noise, candidate_steps=None)
            reference = generate_chunks(sampler, history, env_ids, counts, noise, encode_once=False, steps=3)
            assert own_steps(policy) == own
    finally:
        del net.forward
    many = torch.tensor([True] * 3 + [False] + [True] * 4)
    torch.testing.assert_close(mixed[many], fewer[many], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(mixed[~many], full[~many], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(unchanged, full, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(reference, fewer, atol=1e-5, rtol=1e-4)  # the repeated rows at 3 steps agree
    assert not torch.allclose(fewer[many], full[many], atol=1e-3)  # fewer steps do change the candidates


def test_candidate_steps_beyond_the_bases_are_refused_where_it_has_a_limit(policy):
    paths = policy.config.base_policy_path, policy.config.value_policy_path
    env = {"env_kwargs": {"obs_type": policy._obs, "image_size": 32}}
    with pytest.raises(ValueError, match=r"--policy.candidate_num_inference_steps must be >= 1, got 0"):
        make_bgr(*paths, **env, candidate_num_inference_steps=0)
    if policy.sampler.max_steps is None:  # an ODE integrator takes any number of steps
        assert make_bgr(*paths, **env, candidate_num_inference_steps=1000)[0].sampler.max_steps is None
        return
    with pytest.raises(ValueError, match=r"candidate_num_inference_steps=1000 exceeds the base's 100 training"):
        make_bgr(*paths, **env, candidate_num_inference_steps=1000)


def test_the_task_string_conditions_a_multi_task_dit_chunk(policy):
    """The task's tokens reach the encoder (bgr's history keeps them per env): another task string, the same
    observations and noise, gives another chunk; a batch without a task is refused, not silently text-free."""
    if not policy.sampler.context_keys:
        assert policy.base.config.type == "diffusion"  # no text input to drop
        return
    pre, obs = policy._pre, policy._obs
    other, _, _ = make_bgr(
        policy.config.base_policy_path, policy.config.value_policy_path, env_kwargs={"obs_type": obs, "image_size": 32}
    )
    chunks = []
    for model, task in ((policy, TASK), (other, "push the block to the left corner")):
        batch = point_batch(obs, task)
        model._state = None
        for _ in range(3):
            model.select_action(pre(dict(batch)))
            batch["observation.state"] = batch["observation.state"] + 0.05
        noise = torch.randn(2, *model.sampler.noise_shape, generator=torch.Generator().manual_seed(3))
        with torch.no_grad():
            chunks.append(model.sample_chunks(torch.tensor([0]), torch.tensor([2]), noise=noise))
    assert not torch.allclose(chunks[0], chunks[1], atol=1e-4)
    history = {k: v for k, v in policy._state.history.items() if k not in policy.sampler.context_keys}
    with pytest.raises(ValueError, match="conditions on the task string"):
        policy.sampler.encode(history, torch.tensor([0]))
    assert isinstance(policy.sampler, MultiTaskDiTSampler)
