"""Skew selection (Eq. skew) against naive loops."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_bgr import AvoidanceMemory, skew_select, skew_select_batched


def naive_select(cands, avoid):
    if len(avoid) == 0:
        return 0
    best, best_d = 0, -1.0
    for i in range(cands.shape[0]):
        d = min(float(((avoid[j] - cands[i, t]) ** 2).sum()) for t in range(cands.shape[1]) for j in range(len(avoid)))
        if d > best_d:
            best, best_d = i, d
    return best


@st.composite
def problems(draw):
    n, h, d, m = draw(st.integers(1, 6)), draw(st.integers(1, 5)), draw(st.integers(1, 4)), draw(st.integers(0, 5))
    seed = draw(st.integers(0, 2**31 - 1))
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, h, d, generator=g, dtype=torch.float64), torch.randn(m, d, generator=g, dtype=torch.float64)


@settings(max_examples=80, deadline=None)
@given(problems())
def test_skew_select_matches_naive_loop(prob):
    cands, avoid = prob
    assert skew_select(cands, avoid) == naive_select(cands, avoid)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 5), st.integers(0, 2**31 - 1))
def test_batched_equals_per_env_loop(num_envs, seed):
    g = torch.Generator().manual_seed(seed)
    n, h, d = 5, 4, 3
    cands = torch.randn(num_envs, n, h, d, generator=g)
    mem = AvoidanceMemory(num_envs, d, capacity=2)
    counts = torch.randint(0, 5, (num_envs,), generator=g)
    for c in range(int(counts.max())):
        ids = (counts > c).nonzero().flatten()
        mem.add(ids, torch.randn(len(ids), d, generator=g))
    idx, clearance = skew_select_batched(cands, mem.points, mem.mask)
    for e in range(num_envs):
        pts = mem.env_points(e)
        assert idx[e].item() == skew_select(cands[e], pts)
        if len(pts):
            want = ((cands[e, idx[e]].unsqueeze(1) - pts.unsqueeze(0)) ** 2).sum(-1).min()
            torch.testing.assert_close(clearance[e], want)
        else:
            assert clearance[e] == float("inf")


def test_empty_avoidance_set_returns_first_without_distances():
    cands = torch.full((3, 2, 2), float("nan"))  # any distance computation would see the NaN
    assert skew_select(cands, torch.zeros(0, 2)) == 0


def test_picks_the_chunk_far_from_a_failure():
    toward_fail = torch.stack([torch.tensor([0.1 * t, 0.0]) for t in range(5)])
    away = -toward_fail
    cands = torch.stack([toward_fail, away])
    assert skew_select(cands, torch.tensor([[0.5, 0.0]])) == 1


def test_bad_inputs():
    with pytest.raises(ValueError, match="dim"):
        skew_select(torch.zeros(2, 3, 3), torch.zeros(1, 2))
    with pytest.raises(ValueError, match=r"\[N, H, D\]"):
        skew_select(torch.zeros(2, 3), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="NaN"):
        skew_select(torch.full((2, 3, 2), float("nan")), torch.zeros(1, 2))
    mem = AvoidanceMemory(2, 3)
    with pytest.raises(ValueError, match="NaN"):
        mem.add([0], torch.tensor([[float("nan"), 0, 0]]))
    with pytest.raises(ValueError, match="env ids"):
        mem.add([5], torch.zeros(1, 3))


def test_memory_grows_and_resets():
    mem = AvoidanceMemory(2, 1, capacity=1)
    for v in range(4):
        mem.add([0], torch.tensor([[float(v)]]))
    assert mem.env_points(0).flatten().tolist() == [0, 1, 2, 3]
    assert mem.counts.tolist() == [4, 0]
    mem.reset([0])
    assert mem.counts.tolist() == [0, 0]


@settings(max_examples=60, deadline=None)
@given(problems(), st.sampled_from(["chunk", "end", "heading"]), st.floats(0.0, 3.0))
def test_strategy_points_choice_matches_a_naive_loop_over_the_judged_points(prob, mode, gain):
    """Beyond the paper: a candidate judged by its end point, or by where its first-to-last motion leads."""
    from lerobot_bgr import strategy_points

    cands, avoid = prob
    judged = []
    for c in cands:  # per candidate, by hand
        if mode == "chunk":
            judged.append(c)
        elif mode == "end":
            judged.append(c[-1:])
        else:
            judged.append((c[-1] + gain * (c[-1] - c[0]))[None])
    want = naive_select(torch.stack(judged), avoid)
    assert skew_select(strategy_points(cands, mode, gain), avoid) == want


def test_end_and_heading_judge_where_a_chunk_goes_not_where_it_passes():
    from lerobot_bgr import strategy_points

    fail = torch.tensor([[1.0, 0.0]])
    # A passes close to the failure point and ends far from it; B stays a little off it and ends nearest it
    a = torch.tensor([[0.9, 0.0], [0.0, 0.0], [-1.0, 0.0]])
    b = torch.tensor([[0.0, 0.6], [0.4, 0.4], [0.8, 0.2]])
    cands = torch.stack([a, b])
    assert skew_select(cands, fail) == 1  # the paper's Eq. (skew): A came nearest at some point
    assert skew_select(strategy_points(cands, "end"), fail) == 0
    assert skew_select(strategy_points(cands, "heading", 1.0), fail) == 0
    torch.testing.assert_close(strategy_points(cands, "heading", 0.0), strategy_points(cands, "end"))
    with pytest.raises(ValueError, match="unknown skew points"):
        strategy_points(cands, "path")
    with pytest.raises(ValueError, match="heading_gain"):
        strategy_points(cands, "heading", -1.0)


@settings(max_examples=80, deadline=None)
@given(problems(), st.floats(0.05, 3.0))
def test_min_distance_picks_the_first_candidate_that_clears_every_failure(prob, dist):
    """Beyond the paper (``skew.min_distance``): the first candidate all of whose points stay ``dist`` from every
    failure point; the paper's farthest one where none does; index 0 with no failure."""
    cands, avoid = prob
    want = naive_select(cands, avoid)
    if len(avoid):
        clears = [
            all(float(((avoid[j] - c[t]) ** 2).sum()) >= dist**2 for t in range(c.shape[0]) for j in range(len(avoid)))
            for c in cands
        ]
        want = clears.index(True) if any(clears) else want
    mask = torch.ones(1, len(avoid), dtype=torch.bool)
    idx, _ = skew_select_batched(cands[None], avoid[None], mask, min_distance=dist)
    assert idx.item() == want


def test_min_distance_keeps_the_typical_candidate_the_paper_would_skip():
    fail = torch.tensor([[0.0, 0.0]])
    near, typical, far = ([[0.02, 0.0]], [[0.1, 0.0]], [[1.0, 0.0]])
    cands = torch.tensor([[near, typical, far]])  # [E=1, N=3, H=1, D=2]
    assert skew_select_batched(cands, fail[None])[0].item() == 2  # Eq. (skew): the farthest
    assert skew_select_batched(cands, fail[None], min_distance=0.05)[0].item() == 1  # the first that clears 5 cm
    assert skew_select_batched(cands, fail[None], min_distance=5.0)[0].item() == 2  # none clears: the farthest
    with pytest.raises(ValueError, match="min_distance must be > 0"):
        skew_select_batched(cands, fail[None], min_distance=0.0)
