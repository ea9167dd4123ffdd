"""ProgressMonitor on synthetic value streams."""

import pytest
import torch
from conftest import gaussian_bins
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_bgr import MonitorOptions, ProgressMonitor, progress_upper_bound

T = 100  # expert episode length -> expected progress per step 1/T


def run_stream(monitor, progress_per_env, std_bins=1.0):
    """Feed a [steps, num_envs] progress stream; return the [steps, num_envs] trigger matrix."""
    out = []
    for row in progress_per_env:
        out.append(monitor.update(gaussian_bins(row, std_bins)))
    return torch.stack(out)


def test_expert_rate_never_triggers():
    m = ProgressMonitor(expected_progress_per_step=1 / T, k=20)
    stream = torch.linspace(0, 1, T).unsqueeze(1)
    assert not run_stream(m, stream).any()


def test_stall_triggers_within_about_k_steps():
    k, stall_at = 20, 40
    m = ProgressMonitor(expected_progress_per_step=1 / T, k=k)
    prog = torch.cat([torch.arange(stall_at) / T, torch.full((100,), (stall_at - 1) / T)]).unsqueeze(1)
    trig = run_stream(m, prog)[:, 0]
    first = int(trig.nonzero()[0])
    assert stall_at <= first <= stall_at + k + 2
    assert not trig[:stall_at].any()


def test_nothing_triggers_before_k_steps_of_history():
    k = 20
    m = ProgressMonitor(expected_progress_per_step=1 / T, k=k)
    trig = run_stream(m, torch.zeros(k, 1))  # totally stalled, but only k distributions
    assert not trig.any()
    assert torch.isnan(m.last_upper_bound).all()
    assert m.update(gaussian_bins([0.0]))[0]  # the (k+1)-th has one from k steps ago


def test_history_restarts_after_trigger():
    k = 5
    m = ProgressMonitor(expected_progress_per_step=1 / T, k=k)
    trig = run_stream(m, torch.zeros(3 * (k + 1), 1))[:, 0]
    assert trig.nonzero().flatten().tolist() == [k, 2 * k + 1, 3 * k + 2]
    assert m.steps_in_attempt.tolist() == [0]


def test_envs_are_independent_and_active_mask():
    k = 10
    m = ProgressMonitor(expected_progress_per_step=1 / T, k=k, num_envs=3)
    for step in range(k + 1):
        p = gaussian_bins([0.1, step * 0.05, 0.1])
        trig = m.update(p, active=torch.tensor([True, True, step % 2 == 0]))
    assert trig.tolist() == [True, False, False]
    assert m.steps_in_attempt.tolist() == [0, k + 1, 6]
    m.reset([1])
    assert m.steps_in_attempt.tolist() == [0, 0, 6]


def test_an_env_not_judged_keeps_its_history_and_triggers_on_the_window_once_judged_again():
    """``judge`` (beyond the paper): a stalled env that may not trigger keeps feeding its history (no restart), so
    the first step it is judged again compares with the value k steps before, and it triggers at once."""
    k = 5
    m = ProgressMonitor(expected_progress_per_step=1 / T, k=k, num_envs=2)
    held = torch.tensor([False, True])
    fired = [m.update(gaussian_bins([0.0, 0.0]), judge=held).tolist() for _ in range(3 * k)]
    assert all(f == [False, True] or f == [False, False] for f in fired) and fired[k] == [False, True]
    assert m.steps_in_attempt[0] == 3 * k  # fed every step, never restarted
    assert m.update(gaussian_bins([0.0, 0.0]))[0]  # judged again: the stall is seen without k more steps


def test_per_env_rates_and_ratio_scale_threshold():
    m = ProgressMonitor(expected_progress_per_step=torch.tensor([0.01, 0.02]), k=10, num_envs=2, progress_ratio=0.5)
    torch.testing.assert_close(m.threshold, torch.tensor([0.05, 0.10]))


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 6), st.lists(st.floats(0, 1), min_size=1, max_size=30), st.floats(0, 3))
def test_trigger_matches_brute_force_reference(k, stream, n_std):
    """Replays the rule by hand: keep a list of the attempt's distributions, restart it at each trigger."""
    rate = 0.02
    m = ProgressMonitor(expected_progress_per_step=rate, k=k, n_std=n_std)
    attempt = []
    for x in stream:
        p = gaussian_bins([x], 2.0)
        got = bool(m.update(p)[0])
        attempt.append(p)
        want = False
        if len(attempt) > k:
            want = bool(progress_upper_bound(attempt[-1], attempt[-1 - k], n_std)[0] < k * rate)
        if want:
            attempt = []
        assert got == want


@settings(max_examples=30, deadline=None)
@given(st.sampled_from([(4, 2), (6, 3), (8, 4), (4, 4)]), st.lists(st.floats(0, 1), min_size=1, max_size=40))
def test_strided_trigger_matches_brute_force_reference(k_stride, stream):
    """With ``stride`` s the caller scores every s-th step; the test compares values k steps apart (k/s
    updates), against the threshold of k steps. Reference: the rule by hand on the scored steps."""
    k, stride = k_stride
    rate, n_std = 0.02, 1.0
    m = ProgressMonitor(expected_progress_per_step=rate, k=k, n_std=n_std, stride=stride)
    attempt = []  # (step, distribution) of the attempt's scored steps
    for t, x in enumerate(stream):
        if t % stride:
            continue
        p = gaussian_bins([x], 2.0)
        got = bool(m.update(p)[0])
        attempt.append((t, p))
        past = [q for s, q in attempt if s == t - k]
        want = bool(past) and bool(progress_upper_bound(p, past[0], n_std)[0] < k * rate)
        if want:
            attempt = []
        assert got == want


def test_rows_of_envs_not_judged_are_not_read():
    m = ProgressMonitor(expected_progress_per_step=0.01, k=2, num_envs=2)
    p = gaussian_bins([0.1, 0.2])
    p[1] = float("nan")  # env 1 is not scored at this step
    m.update(p, active=torch.tensor([True, False]))
    assert torch.isnan(m.last_value_mean[1]) and not torch.isnan(m.last_value_mean[0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"k": 0}, "k must"),
        ({"k": 10, "stride": 3}, "divide --policy.k=10"),
        ({"stride": 0}, "stride must"),
        ({"num_envs": 0}, "num_envs"),
        ({"expected_progress_per_step": 0.0}, r"\(0, 1\]"),
        ({"expected_progress_per_step": [0.1, 0.1, 0.1], "num_envs": 2}, "one value per env"),
        ({"n_std": float("nan")}, "n_std"),
    ],
)
def test_bad_construction(kwargs, match):
    kw = {"expected_progress_per_step": 0.01} | kwargs
    with pytest.raises(ValueError, match=match):
        ProgressMonitor(**kw)


def test_bad_updates():
    m = ProgressMonitor(expected_progress_per_step=0.01, k=3, num_envs=2, num_bins=50)
    with pytest.raises(ValueError, match="num_envs=2"):
        m.update(gaussian_bins([0.1, 0.2, 0.3]))
    with pytest.raises(ValueError, match="num_bins=50"):
        m.update(torch.full((2, 10), 0.1))
    bad = gaussian_bins([0.1, 0.2])
    bad[1, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        m.update(bad)
    with pytest.raises(ValueError, match="sum to 1"):
        m.update(gaussian_bins([0.1, 0.2]) * 2)
    with pytest.raises(ValueError, match="num_envs, num_bins"):
        m.update(gaussian_bins([0.1])[0])


def test_positional_signature_and_missing_rate():
    m = ProgressMonitor(10, 1.0, 0.05, 2, 0.5)
    assert (m.k, m.n_std, m.num_envs, m.progress_ratio) == (10, 1.0, 2, 0.5)
    torch.testing.assert_close(m.threshold, torch.tensor([0.25, 0.25]))
    with pytest.raises(ValueError, match="expected_progress_per_step is required"):
        ProgressMonitor(k=5)


@pytest.mark.parametrize("skip_near_done", [False, True])
def test_skip_near_done_spares_a_value_at_its_top_bin_and_only_it(skip_near_done):
    """The paper's test calls a head that reads ~1 over the last frames of a good attempt a shortfall (it cannot
    rise by the expected 0.2 over k = 10 steps); ``skip_near_done`` spares it, and still cuts a value stuck at 0.3."""
    m = ProgressMonitor(expected_progress_per_step=0.02, k=10, num_envs=2, skip_near_done=skip_near_done)
    fired = torch.zeros(2, dtype=torch.bool)
    for _ in range(15):
        fired |= m.update(gaussian_bins([0.97, 0.3]))
    assert fired.tolist() == [not skip_near_done, True]
    opts = MonitorOptions(k=10, skip_near_done=skip_near_done)
    assert ProgressMonitor.from_options(opts, 2, 0.02).skip_near_done == skip_near_done  # every replay gets it
