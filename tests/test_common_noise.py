"""Common random numbers (``evaluate(..., common_noise=True)``, ``benchmarks/ablation.py --common-noise``): each
episode draws its diffusion noise from its own stream seeded by its start state, so its rollout does not depend
on the other episodes of its batch, and two methods on one start state act identically until they first draw
differently (bgr: after its first trigger) -- for every base type bgr wraps (``diffusion``; ``multi_task_dit`` with
both objectives, over a tiny offline CLIP)."""

import numpy as np
import pytest
import torch
from point_policies import make_bgr, make_checkpoint, point_value_config, record_point_demos, tiny_diffusion_config
from tiny_clip import offline_clip

from lerobot_bgr_envs.point import PointGoalsEnv
from lerobot_bgr_tools.evaluate import evaluate
from lerobot_bgr_tools.small_models import tiny_multi_task_dit_config
from lerobot_policy_bgr.bgr.sampling import NoiseStreams

SEEDS = [3, 0, 7, 1]


BASES = ["diffusion", "multi_task_dit:diffusion", "multi_task_dit:flow_matching"]


@pytest.fixture(scope="module", params=BASES)
def ckpts(request, tmp_path_factory):
    """Untrained (random-weight) sub-policies: the chunks are noise-driven, so any noise leak shows."""
    tmp = tmp_path_factory.mktemp(request.param.replace(":", "_"))
    record_point_demos(tmp / "demos", episodes=8)
    value = make_checkpoint(point_value_config(), tmp / "demos", tmp / "value")
    if request.param == "diffusion":
        yield make_checkpoint(tiny_diffusion_config(), tmp / "demos", tmp / "base"), value
        return
    with offline_clip(tmp_path_factory.getbasetemp()) as clip:
        cfg = tiny_multi_task_dit_config(clip, objective=request.param.split(":")[1])
        yield make_checkpoint(cfg, tmp / "demos", tmp / "base"), value


def wavy_values(frequency: float):
    """One-hot progress that rises and falls with the robot's x (a function of the observation only, so a
    rollout stays a function of its noise): episodes trigger, at steps that differ between them."""

    def values(batch) -> torch.Tensor:
        x = batch["observation.state"][:, 0].float()
        bins = ((torch.sin(frequency * x) + 1.0) * 24.5).long().clamp(0, 49)
        return torch.nn.functional.one_hot(bins, 50).float()

    return values


def policy_config(ckpts):
    from lerobot.configs.policies import PreTrainedConfig

    return PreTrainedConfig.from_pretrained(ckpts[0])


def rollouts(ckpts, mode: str, batch_size: int, common_noise: bool):
    """Per episode: the actions the env was given, and the env steps the monitor triggered at."""
    policy, pre, post = make_bgr(*ckpts, mode=mode, expected_progress_per_step=0.05, k=6)
    policy._value_distribution = wavy_values(13.0)
    torch.manual_seed(0)
    frames: list = []
    outcomes = evaluate(
        policy, pre, post, lambda: PointGoalsEnv(task="test"), SEEDS, horizon=40, batch_size=batch_size,
        episode_frames=frames, common_noise=common_noise,
    )  # fmt: skip
    actions = [np.stack([f["action"] for f in episode]) for episode in frames]
    return actions, [o.trigger_steps for o in outcomes]


def test_an_episode_does_not_depend_on_its_batch_with_common_noise(ckpts):
    alone, trig_alone = rollouts(ckpts, "bgr", 1, True)
    batched, trig_batched = rollouts(ckpts, "bgr", 4, True)
    assert any(trig_alone) and len({tuple(t) for t in trig_alone}) > 1  # some envs fail, not all alike
    assert trig_alone == trig_batched
    for a, b in zip(alone, batched, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)
    # the global generator's order of rows is what couples them otherwise
    plain_alone, _ = rollouts(ckpts, "bgr", 1, False)
    plain_batched, _ = rollouts(ckpts, "bgr", 4, False)
    pairs = zip(plain_alone, plain_batched, strict=True)
    assert any(a.shape != b.shape or not np.allclose(a, b, atol=1e-5) for a, b in pairs)


def test_two_methods_act_alike_until_bgr_first_triggers(ckpts):
    # the base in one batch of four, bgr one episode at a time: with the global generator even their first
    # chunks would differ (the rows' order in the batch decides whose noise is whose)
    base, _ = rollouts(ckpts, "base", 4, True)
    bgr, triggers = rollouts(ckpts, "bgr", 1, True)
    assert all(triggers), "every episode should trigger at this pace"
    # with the untrained flow-matching base every episode here first triggers at the first step it can (k = 6, seen
    # on this machine), so its prefixes cover the first chunk only; the denoising bases' cross a chunk boundary
    if getattr(policy_config(ckpts), "objective", None) != "flow_matching":
        assert max(t[0] for t in triggers) > 8, "one prefix should span more than one chunk"
    for a, b, t in zip(base, bgr, triggers, strict=True):
        first = t[0]  # the action at the trigger step is already the recovery's
        np.testing.assert_allclose(a[:first], b[:first], atol=1e-5)
        assert not np.allclose(a[first : first + 5], b[first : first + 5], atol=1e-5)


def test_streams_are_refused_for_a_sampler_that_draws_at_every_step(ckpts):
    policy, _, _ = make_bgr(*ckpts)
    policy.base.config.noise_scheduler_type = "DDPM"
    if getattr(policy.base.config, "objective", None) == "flow_matching":
        policy.seed_noise([0, 1])  # an ODE integrator draws no noise after the first: streams are exact
    else:
        with pytest.raises(ValueError, match="DDIM"):
            policy.seed_noise([0, 1])
    streams = NoiseStreams(make_bgr(*ckpts)[0].sampler, [5, 6])
    with pytest.raises(ValueError, match="seeded for 2 envs"):
        streams.draw(torch.tensor([2]), torch.tensor([1]))


def test_common_noise_needs_a_policy_with_streams():
    class Plain:
        def reset(self):
            pass

    with pytest.raises(ValueError, match="seed_noise"):
        evaluate(Plain(), None, None, PointGoalsEnv, [0], horizon=5, common_noise=True)
