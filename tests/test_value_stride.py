"""``--policy.value_stride``: the value head scores each env every s-th step (staggered across envs, or
aligned: all envs on the same steps), and the monitor then triggers exactly where the rule on those scored
steps says (a departure from the paper's every step, off by default)."""

import numpy as np
import pytest
import torch
from lerobot.envs.utils import preprocess_observation
from point_policies import make_bgr, untrained_checkpoints

from lerobot_bgr import progress_upper_bound
from lerobot_bgr_envs.point import PointGoalsEnv


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    return untrained_checkpoints(tmp_path_factory.mktemp("stride"))


def batch_of(n: int):
    env = PointGoalsEnv()
    raw = {"agent_pos": np.zeros((n, 2), np.float32), "environment_state": np.repeat(env.goals.flatten()[None], n, 0)}
    batch = preprocess_observation(raw)
    batch["task"] = ["reach"] * n
    return batch


def scripted_values(num_envs: int, steps: int, seed: int = 0) -> torch.Tensor:
    """``[steps, E, 50]`` one-hot progress: each env advances, stalls or slips at random."""
    rng = np.random.default_rng(seed)
    idx = np.clip(np.cumsum(rng.choice([-1, 0, 0, 1, 2], size=(steps, num_envs)), 0), 0, 49)
    return torch.nn.functional.one_hot(torch.from_numpy(idx), 50).float()


@pytest.mark.parametrize(("stride", "phase"), [(2, "staggered"), (4, "staggered"), (4, "aligned")])
def test_strided_scoring_runs_the_head_on_one_env_in_s_and_triggers_by_the_rule(ckpts, stride, phase):
    num_envs, steps, k = 4, 60, 8
    policy, pre, _ = make_bgr(*ckpts, mode="bgr_no_skew", k=k, value_stride=stride, max_recoveries=None,
                              value_stride_phase=phase, recovery={"max_steps": 3})  # fmt: skip
    trace = scripted_values(num_envs, steps)
    scored_rows, t = [], [0]

    def fake(batch):  # the value head: which rows it is asked for, and the scripted answer for them
        rows = batch["observation.state"].shape[0]
        scored_rows.append(rows)
        due = policy.controller.values_due.nonzero().flatten() if rows < num_envs else torch.arange(num_envs)
        return trace[t[0], due]

    policy._value_distribution = fake
    batch = pre(batch_of(num_envs))
    for t[0] in range(steps):
        policy.select_action(dict(batch))
    assert sum(scored_rows) == num_envs * steps // stride  # either way: one env-step in `stride` is scored
    if phase == "staggered":  # spread: about num_envs / stride envs at every step
        assert max(scored_rows) <= -(-num_envs // stride)
    else:  # one batched pass over every env, every stride-th step
        assert scored_rows == [num_envs] * (steps // stride)
    # the rule by hand, per env, on its scored steps: restart the attempt at each trigger, skip recoveries
    records = policy.telemetry
    threshold = k * policy.monitor_kwargs()["expected_progress_per_step"]
    for e in range(num_envs):
        mine = [r for r in records if r.env_index == e]
        attempt: dict[int, torch.Tensor] = {}
        for r in mine:
            # a recovery step (not the trigger step, which was judged) is not judged
            was_recovering = r.recovering and not r.triggered
            offset = e if phase == "staggered" else 0  # no env resets here: the shared clock is r.step
            judged = (r.step + offset) % stride == 0 and not was_recovering
            assert np.isnan(r.value_mean) != judged, (e, r.step)
            want = False
            if judged:
                p = trace[r.step, e][None]
                attempt[r.step] = p
                past = attempt.get(r.step - k)
                want = past is not None and bool(progress_upper_bound(p, past, 2.0)[0] < threshold)
            assert r.triggered == want, (e, r.step)
            if want or was_recovering:
                attempt = {}
    assert any(r.triggered for r in records)  # the scripted stalls do trigger


def test_a_stride_that_does_not_divide_k_is_refused_at_build(ckpts):
    with pytest.raises(ValueError, match=r"--policy.value_stride must be >= 1 and divide --policy.k=8, got 3"):
        make_bgr(*ckpts, k=8, value_stride=3)


def test_an_unknown_stride_phase_is_refused_at_build(ckpts):
    with pytest.raises(ValueError, match=r"--policy.value_stride_phase must be one of staggered, aligned, got 'even'"):
        make_bgr(*ckpts, k=8, value_stride=4, value_stride_phase="even")
