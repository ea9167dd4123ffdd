"""Progress math against brute-force references."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_bgr import (
    bellman_suboptimal,
    delta_distribution,
    delta_support,
    expected_progress,
    kstep_bellman_target,
    progress_to_bin,
    progress_upper_bound,
    soft_bin_targets,
)


def distributions(batch: int, bins: int):
    weights = st.lists(st.floats(0, 1, allow_nan=False), min_size=bins, max_size=bins).filter(lambda w: sum(w) > 1e-3)
    return st.lists(weights, min_size=batch, max_size=batch).map(
        lambda rows: torch.tensor([[x / sum(r) for x in r] for r in rows], dtype=torch.float64)
    )


@st.composite
def pairs(draw):
    bins = draw(st.integers(2, 12))
    batch = draw(st.integers(1, 4))
    return draw(distributions(batch, bins)), draw(distributions(batch, bins))


def brute_delta(p_now, p_past):
    b = p_now.shape[-1]
    out = torch.zeros(p_now.shape[0], 2 * b - 1, dtype=p_now.dtype)
    for n in range(p_now.shape[0]):
        for i in range(b):
            for j in range(b):
                out[n, i - j + b - 1] += p_now[n, i] * p_past[n, j]
    return out


@settings(max_examples=60, deadline=None)
@given(pairs())
def test_delta_distribution_matches_double_loop(pq):
    p, q = pq
    torch.testing.assert_close(delta_distribution(p, q), brute_delta(p, q))


@settings(max_examples=60, deadline=None)
@given(pairs(), st.floats(0, 4))
def test_upper_bound_equals_moments_of_delta_distribution(pq, n_std):
    p, q = pq
    d = brute_delta(p, q)
    support = delta_support(p.shape[-1], torch.float64)
    mean = d @ support
    std = torch.sqrt((d @ support**2 - mean**2).clamp_min(0))
    torch.testing.assert_close(progress_upper_bound(p, q, n_std), mean + n_std * std)


def test_delta_distribution_batched_over_leading_dims():
    p = torch.softmax(torch.randn(2, 3, 7, dtype=torch.float64), -1)
    q = torch.softmax(torch.randn(2, 3, 7, dtype=torch.float64), -1)
    d = delta_distribution(p, q)
    assert d.shape == (2, 3, 13)
    torch.testing.assert_close(d[1], brute_delta(p[1], q[1]))
    torch.testing.assert_close(d.sum(-1), torch.ones(2, 3, dtype=torch.float64))


def test_point_masses_give_exact_difference():
    p = torch.zeros(1, 50)
    q = torch.zeros(1, 50)
    p[0, 30], q[0, 10] = 1, 1
    d = delta_distribution(p, q)
    assert d[0].argmax().item() == 20 + 49
    assert progress_upper_bound(p, q).item() == pytest.approx(20 / 50)


def test_bin_convention():
    x = torch.tensor([0.0, 0.0199, 0.02, 0.5, 0.999, 1.0])
    assert progress_to_bin(x, 50).tolist() == [0, 0, 1, 25, 49, 49]
    onehot = torch.nn.functional.one_hot(torch.tensor([0, 49]), 50).float()
    torch.testing.assert_close(expected_progress(onehot), torch.tensor([0.01, 0.99]))


def test_soft_targets_hand_computed():
    t = soft_bin_targets(torch.tensor([0.5, 0.0, 1.0, 0.03]), 50)
    third, half = 1 / 3, 1 / 2
    assert t[0, 24:27].tolist() == pytest.approx([third] * 3) and t[0].sum() == pytest.approx(1)
    assert t[1, :2].tolist() == pytest.approx([half, half]) and t[1, 2:].sum() == 0
    assert t[2, 48:].tolist() == pytest.approx([half, half]) and t[2, :48].sum() == 0
    assert t[3, :3].tolist() == pytest.approx([third] * 3)  # 0.03 -> bin 1


@pytest.mark.parametrize(
    "bad, match",
    [
        (torch.tensor([[0.5, 0.6]]), "sum to 1"),
        (torch.tensor([[float("nan"), 1.0]]), "NaN"),
        (torch.tensor([[-0.1, 1.1]]), "negative"),
        (torch.tensor([[1, 0]]), "floating-point"),
    ],
)
def test_bad_distributions_raise(bad, match):
    good = torch.tensor([[0.5, 0.5]])
    with pytest.raises(ValueError, match=match):
        progress_upper_bound(bad, good)


def test_mismatched_shapes_raise():
    with pytest.raises(ValueError, match="same shape"):
        delta_distribution(torch.full((1, 4), 0.25), torch.full((1, 5), 0.2))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        progress_to_bin(torch.tensor([1.2]))


@settings(max_examples=100, deadline=None)
@given(st.integers(5, 400), st.integers(1, 60), st.floats(0, 1), st.floats(0, 1))
def test_bellman_rule_is_the_progress_rule(T, k, x_past, x_now):
    """gamma=1, r=-1, V = -T(1-progress): V(s_{t-k}) > V(s_t) - k  <=>  progress gain < k / T."""
    v_past = torch.tensor(-T * (1 - x_past), dtype=torch.float64)
    v_now = torch.tensor(-T * (1 - x_now), dtype=torch.float64)
    gain = x_now - x_past
    if abs(gain - k / T) < 1e-9:
        return  # on the boundary floating point decides
    assert bool(bellman_suboptimal(v_past, v_now, k)) == (gain < k / T)


def test_kstep_target_discounted_and_success():
    v = torch.tensor([-5.0, -5.0])
    gamma, k = 0.9, 3
    expected = gamma**k * -5.0 + sum(gamma**m * -1.0 for m in range(k))
    y = kstep_bellman_target(v, k, gamma=gamma, r_plus=2.0, now_is_success=torch.tensor([False, True]))
    assert y[0].item() == pytest.approx(expected)
    assert y[1].item() == pytest.approx(gamma**k * 2.0 + expected - gamma**k * -5.0)
    with pytest.raises(ValueError, match="k must be"):
        kstep_bellman_target(v, 0)
    with pytest.raises(ValueError, match="gamma"):
        kstep_bellman_target(v, 1, gamma=0.0)
    assert math.isclose(kstep_bellman_target(torch.tensor(0.0), 4).item(), -4.0)
