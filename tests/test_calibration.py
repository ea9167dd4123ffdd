"""Calibrating progress_ratio on successful rollouts, checked against the ProgressMonitor it configures."""

import json
import math

import pytest
import torch
from conftest import gaussian_bins
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_bgr import ProgressMonitor
from lerobot_bgr.calibration import calibrate_progress_ratio, min_progress_ratio

T = 100
RATE = 1 / T


def first_trigger(probs, ratio, k=20, n_std=2.0, judged=None):
    """Brute force: feed the rollout to a monitor, step by step (judging only the ``judged`` steps, as the
    policy's ``judge`` rules do); index of the first trigger or None."""
    m = ProgressMonitor(k=k, n_std=n_std, expected_progress_per_step=RATE, progress_ratio=ratio)
    for t, p in enumerate(probs):
        judge = None if judged is None else judged[t : t + 1]
        if m.update(p.unsqueeze(0), judge=judge)[0]:
            return t
    return None


def rollout(speeds, stall=0):
    """A value stream moving at a piecewise pace (fraction of the expert's), with an optional stall."""
    prog, x = [], 0.0
    for s in speeds:
        x = min(1.0, x + s * RATE)
        prog.append(x)
    prog[len(prog) // 2 : len(prog) // 2] = [prog[len(prog) // 2]] * stall
    return gaussian_bins(prog, std_bins=1.0)


@settings(max_examples=40, deadline=None)
@given(
    speeds=st.lists(st.floats(0.3, 1.6), min_size=25, max_size=90),
    stall=st.integers(0, 15),
    k=st.integers(2, 20),
)
def test_min_ratio_is_the_monitors_tipping_point(speeds, stall, k):
    probs = rollout(speeds, stall)
    r = min_progress_ratio(probs, k, 2.0, RATE)
    if math.isinf(r):
        assert len(probs) <= k
        return
    slack = 1e-3 * abs(r) + 1e-5  # the monitor runs in float32
    if r - slack > 0:
        assert first_trigger(probs, r - slack, k) is None  # just below: the rollout finishes untouched
    assert first_trigger(probs, max(r, 0) + slack, k) is not None  # just above: it is cut


@settings(max_examples=40, deadline=None)
@given(
    speeds=st.lists(st.floats(0.3, 1.6), min_size=25, max_size=90),
    stall=st.integers(0, 15),
    k=st.integers(2, 20),
    data=st.data(),
)
def test_min_ratio_under_a_judge_mask_is_that_monitors_tipping_point(speeds, stall, k, data):
    """With ``judge``, the monitor reads every value but triggers only at judged steps: the score is the
    minimum over those, and a stall at unjudged steps (a re-grasp after the grasp) no longer sets it."""
    probs = rollout(speeds, stall)
    judged = torch.tensor(data.draw(st.lists(st.booleans(), min_size=len(probs), max_size=len(probs))))
    r = min_progress_ratio(probs, k, 2.0, RATE, judged)
    assert r >= min_progress_ratio(probs, k, 2.0, RATE)  # fewer steps judged: never a stricter score
    if math.isinf(r):
        assert len(probs) <= k or not judged[k:].any()
        assert first_trigger(probs, 1.0, k, judged=judged) is None
        return
    slack = 1e-3 * abs(r) + 1e-5
    if r - slack > 0:
        assert first_trigger(probs, r - slack, k, judged=judged) is None
    t = first_trigger(probs, max(r, 0) + slack, k, judged=judged)
    assert t is not None and judged[t]


def test_judge_masks_must_match_the_rollouts():
    probs = rollout([1.0] * 40)
    with pytest.raises(ValueError, match="one flag per step"):
        min_progress_ratio(probs, 5, 2.0, RATE, torch.ones(39, dtype=torch.bool))
    with pytest.raises(ValueError, match="2 masks for 1 rollouts"):
        calibrate_progress_ratio([probs], k=5, n_std=2.0, expected_progress_per_step=RATE, judged=[None, None])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.lists(st.floats(0.4, 1.5), min_size=30, max_size=80), min_size=1, max_size=6))
def test_calibrated_ratio_spares_every_successful_rollout(pace_lists):
    traces = [rollout(p) for p in pace_lists]
    cal = calibrate_progress_ratio(traces, k=20, n_std=2.0, expected_progress_per_step=RATE, margin=0.9)
    assert 0 < cal.progress_ratio <= 1
    assert all(first_trigger(p, cal.progress_ratio) is None for p in traces)


def test_slow_base_gets_a_lower_ratio_and_a_stall_still_triggers():
    slow = [rollout([0.6] * 160) for _ in range(3)]  # a working base at 60 % of the expert's pace
    assert all(first_trigger(p, 1.0) is not None for p in slow)  # the paper's threshold cuts all of them
    cal = calibrate_progress_ratio(slow, k=20, n_std=2.0, expected_progress_per_step=RATE)
    assert 0.3 < cal.progress_ratio < 0.9
    assert all(first_trigger(p, cal.progress_ratio) is None for p in slow)
    stuck = rollout([0.6] * 40 + [0.0] * 60)  # the same pace, then no progress
    assert first_trigger(stuck, cal.progress_ratio) is not None


def test_never_stricter_than_the_paper():
    fast = [rollout([1.6] * 60)]
    assert calibrate_progress_ratio(fast, k=20, n_std=2.0, expected_progress_per_step=RATE).progress_ratio == 1.0


def test_quantile_lets_the_slowest_rollouts_be_cut():
    traces = [rollout([s] * 80) for s in (0.5, 0.7, 0.9, 1.1)]
    strict = calibrate_progress_ratio(traces, k=20, n_std=2.0, expected_progress_per_step=RATE)
    loose = calibrate_progress_ratio(
        traces, k=20, n_std=2.0, expected_progress_per_step=RATE, quantile=0.34
    )  # 2nd of 4
    assert loose.progress_ratio > strict.progress_ratio
    cut = [first_trigger(p, loose.progress_ratio) is not None for p in traces]
    assert cut == [True, False, False, False]


def test_rollouts_that_lost_progress_are_recorded_not_used():
    lost = gaussian_bins([0.1 * i for i in range(5)] + [0.1] * 30 + [0.5 + 0.01 * i for i in range(40)], 1.0)
    ok = rollout([0.6] * 120)
    cal = calibrate_progress_ratio([lost, ok], k=20, n_std=2.0, expected_progress_per_step=RATE)
    assert cal.per_rollout_min_ratio[0] <= 0 < cal.per_rollout_min_ratio[1]
    assert cal.progress_ratio == pytest.approx(0.9 * cal.per_rollout_min_ratio[1])
    assert cal.to_dict()["n_rollouts"] == 2 and cal.n_used == 1


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"successful_traces": []}, "no successful rollouts"),
        ({"quantile": 1.0}, "quantile"),
        ({"margin": 0.0}, "margin"),
        ({"successful_traces": [torch.full((30, 50), float("nan"))]}, "NaN"),
        ({"successful_traces": [torch.ones(30)]}, r"\[T, num_bins\]"),
    ],
)
def test_bad_input_is_named(kwargs, match):
    args = {"successful_traces": [rollout([1.0] * 40)], "k": 20, "n_std": 2.0, "expected_progress_per_step": RATE}
    with pytest.raises(ValueError, match=match):
        calibrate_progress_ratio(**(args | kwargs))


def test_all_successes_lost_progress_is_an_error():
    lost = gaussian_bins([0.5] * 10 + [0.1] * 30, 1.0)
    with pytest.raises(ValueError, match="lost progress"):
        calibrate_progress_ratio([lost], k=20, n_std=2.0, expected_progress_per_step=RATE)


def test_calibration_record_uses_successes_only_and_explains_a_fallback():
    from lerobot_bgr_tools.calibrate import calibration_record
    from lerobot_bgr_tools.evaluate import EpisodeOutcome

    slow, stuck = rollout([0.6] * 150), rollout([0.6] * 30 + [0.0] * 100)
    outcomes = [
        EpisodeOutcome(seed=s, success=ok, steps=150, policy_steps=150, recoveries=0)
        for s, ok in ((7, True), (8, False))
    ]
    monitor = {"k": 20, "n_std": 2.0, "expected_progress_per_step": RATE}
    rec = calibration_record(outcomes, [slow, stuck], monitor)
    assert rec["seeds"] == [7, 8] and rec["base_success"] == 0.5 and rec["n_rollouts"] == rec["n_used"] == 1
    assert rec["progress_ratio"] == pytest.approx(0.9 * min_progress_ratio(slow, 20, 2.0, RATE))
    none = calibration_record(outcomes[1:], [stuck], monitor)
    assert none["progress_ratio"] == 1.0 and none["n_rollouts"] == 0 and "no successful" in none["reason"]
    conformal = calibration_record(outcomes, [slow, stuck], monitor, target_rate=0.5, margin=1.0)  # j = 1 of 1
    assert conformal["progress_ratio"] == pytest.approx(min_progress_ratio(slow, 20, 2.0, RATE))
    assert conformal["target_false_trigger_rate"] == 0.5 and conformal["quantile"] == 0.5
    few = calibration_record(outcomes, [slow, stuck], monitor, target_rate=0.1)
    assert few["progress_ratio"] == 1.0 and "it needs at least 9" in few["reason"]
    pac = calibration_record(outcomes, [slow, stuck], monitor, target_rate=0.1, confidence=0.9)
    # P(Binomial(n, 0.1) = 0) <= 0.1 first at n = 22: the training-conditional rule needs 22 successes for j = 1
    assert pac["progress_ratio"] == 1.0 and "with confidence 0.9: it needs at least 22" in pac["reason"]
    assert few["per_rollout_min_ratio"] == [pytest.approx(min_progress_ratio(slow, 20, 2.0, RATE))]  # still kept


def test_a_refused_calibration_is_written_but_said_loudly_with_what_to_try(tmp_path, capsys):
    """calibrate's output on a refusal: the record (paper's ratio and the reason), no "evaluate with" line, and on
    stderr what to try for that reason."""
    from lerobot_bgr_tools.calibration_report import write_record

    why = "5 of 12 successful rollouts lost progress with confidence (score <= 0: cut at any ratio)"
    lost = {"progress_ratio": 1.0, "n_rollouts": 12, "n_used": 0, "seeds": list(range(16)), "reason": why}
    write_record(lost, tmp_path / "cal.json")
    out, err = capsys.readouterr()
    assert "evaluate with" not in out and "CALIBRATION REFUSED: 5 of 12" in err
    assert "--policy.learn_from_failures=true" in err and "--k" in err and "--episodes" not in err
    few = lost | {"reason": "3 successful rollouts cannot bound the false-trigger rate at 0.1: it needs at least 9"}
    write_record(few, tmp_path / "cal2.json")
    assert "more base rollouts (--episodes)" in capsys.readouterr().err
    assert json.loads((tmp_path / "cal.json").read_text())["reason"] == lost["reason"]


def test_benchmark_calibration_falls_back_to_the_quantile_rule_and_says_why():
    from lerobot_bgr_tools.benchmark_base import benchmark_calibration
    from lerobot_bgr_tools.evaluate import EpisodeOutcome

    fast, slow = rollout([0.8] * 100), rollout([0.5] * 150)
    outcomes = [EpisodeOutcome(seed=s, success=True, steps=150, policy_steps=150, recoveries=0) for s in range(9)]
    monitor = {"k": 20, "n_std": 2.0, "expected_progress_per_step": RATE}
    traces = [slow] + [fast] * 8
    # 9 successes certify 0.2 (j = 2): the 2nd-smallest score (a fast one), times the 0.9 margin
    cert = benchmark_calibration(outcomes, traces, monitor, 0.2)
    assert cert["target_false_trigger_rate"] == 0.2 and "conformal_refused" not in cert
    assert cert["progress_ratio"] == pytest.approx(0.9 * min_progress_ratio(fast, 20, 2.0, RATE))
    # 3 successes cannot certify 0.2: the quantile-0 rule (the slowest sets it), with the reason kept
    few = benchmark_calibration(outcomes[:3], traces[:3], monitor, 0.2)
    assert few["target_false_trigger_rate"] is None and "it needs at least 4" in few["conformal_refused"]
    assert few["progress_ratio"] == pytest.approx(0.9 * min_progress_ratio(slow, 20, 2.0, RATE))
    assert benchmark_calibration(outcomes[:3], traces[:3], monitor, None) == {
        k: v for k, v in few.items() if k != "conformal_refused"
    }
    # under a preset's judge rule both rules score only the judged steps
    masks = [torch.arange(len(t)) < 60 for t in traces]
    judged = benchmark_calibration(outcomes[:3], traces[:3], monitor, 0.2, masks[:3], "before_grasp")
    assert judged["judge"] == "before_grasp" and few["judge"] == "always"
    assert judged["per_rollout_min_ratio"][0] == pytest.approx(min_progress_ratio(slow, 20, 2.0, RATE, masks[0]))
    assert 0 < min_progress_ratio(slow, 20, 2.0, RATE) < min_progress_ratio(fast, 20, 2.0, RATE) < 1 / 0.9


def random_rollout(rng):
    """A successful rollout drawn from one distribution: its own pace, per-step jitter, sometimes a pause."""
    pace = rng.uniform(0.35, 1.4)
    speeds = [max(0.05, pace + rng.gauss(0, 0.3)) for _ in range(rng.randint(40, 90))]
    return rollout(speeds, stall=rng.choice([0, 0, 0, 4, 8, 12]))


def test_conformal_ratio_bounds_the_cut_rate_of_new_successful_rollouts():
    """Split-conformal: over repeated calibration sets, the share of fresh successful rollouts of the same
    distribution that the monitor cuts stays at j / (n + 1) <= alpha (and is not vacuously zero)."""
    import random

    from lerobot_bgr.calibration import conformal_progress_ratio

    rng, alpha, n, fresh = random.Random(0), 0.1, 29, 40
    rates = []
    for _ in range(12):
        cal = conformal_progress_ratio([random_rollout(rng) for _ in range(n)], k=20, n_std=2.0,
                                       expected_progress_per_step=RATE, target_false_trigger_rate=alpha)  # fmt: skip
        assert cal.quantile == pytest.approx(3 / 30)  # j = floor(0.1 * 30) = 3
        held_out = [random_rollout(rng) for _ in range(fresh)]
        cut = [min_progress_ratio(p, 20, 2.0, RATE) < cal.progress_ratio for p in held_out]
        rates.append(sum(cut) / fresh)
        # the score is the monitor's tipping point: check the monitor itself on a few
        for p, c in list(zip(held_out, cut, strict=True))[:3]:
            assert (first_trigger(p, cal.progress_ratio) is not None) == c
    mean = sum(rates) / len(rates)
    assert 0.02 < mean <= alpha + 0.05, rates


def test_conformal_ratio_refuses_what_it_cannot_bound():
    from lerobot_bgr.calibration import conformal_progress_ratio

    ok = [rollout([1.0] * 60) for _ in range(5)]
    args = dict(k=20, n_std=2.0, expected_progress_per_step=RATE)
    with pytest.raises(ValueError, match="cannot bound the false-trigger rate at 0.1: it needs at least 9"):
        conformal_progress_ratio(ok, target_false_trigger_rate=0.1, **args)
    with pytest.raises(ValueError, match="must lie in"):
        conformal_progress_ratio(ok, target_false_trigger_rate=0.0, **args)
    lost = rollout([1.0] * 30 + [-1.0] * 15 + [1.0] * 30)  # gave progress back with confidence: score <= 0
    with pytest.raises(ValueError, match=r"4 of 5 successful rollouts lost progress with confidence .* allows 1:"):
        conformal_progress_ratio([lost] * 4 + ok[:1], target_false_trigger_rate=0.4, **args)  # j = 2
    cal = conformal_progress_ratio([lost] + ok, target_false_trigger_rate=0.3, **args)  # j = 2: an intact one
    assert 0 < cal.progress_ratio <= 1 and cal.target_false_trigger_rate == 0.3


@settings(max_examples=25, deadline=None)
@given(
    speeds=st.lists(st.floats(0.0, 1.6), min_size=30, max_size=80),
    stall=st.integers(0, 20),
    stride=st.sampled_from([1, 2, 5]),
    start=st.integers(0, 40),
    data=st.data(),
)
def test_replaying_a_trace_finds_the_monitors_first_trigger_from_a_start(speeds, stall, stride, start, data):
    """calibration.first_trigger against a monitor fed only the scored steps by hand."""
    from lerobot_bgr.calibration import first_trigger as replay

    phase = data.draw(st.integers(0, stride - 1))
    probs = rollout(speeds, stall)
    monitor = {"k": 10, "n_std": 2.0, "expected_progress_per_step": RATE, "progress_ratio": 0.8}
    m = ProgressMonitor(**monitor, stride=stride)
    want = None
    for t in range(len(probs)):
        if t % stride == phase and m.update(probs[t].unsqueeze(0))[0] and t >= start and want is None:
            want = t
    assert replay(probs, monitor, stride=stride, start=start, phase=phase) == want


def test_monitor_replay_calibrates_on_half_the_successes_and_measures_on_the_other():
    """benchmarks/monitor_replay.py on synthetic traces: steady successes are spared at the calibrated ratio, a
    success with a deep dip is scored below 0, and a stall after its flagged onset is caught."""

    from lerobot_bgr_tools.studies import monitor_replay as mod

    steady = [rollout([0.4 + 0.02 * i] * 90) for i in range(12)]  # slower than the experts: the paper cuts them
    dip = gaussian_bins([min(1.0, 0.008 * t) if not 40 <= t < 50 else 0.1 for t in range(100)], std_bins=1.0)
    stall = rollout([0.9] * 40 + [0.0] * 50)
    runs = {"train": [(True, None, t) for t in [*steady, dip]], "test": [(False, 40, stall)]}
    base = {"expected_progress_per_step": RATE, "num_bins": 50, "k": 20, "n_std": 2.0}
    rows = mod.evaluate_setting(runs, base, k=10, n_std=2.0, targets=[0.3])
    paper, calibrated = rows
    assert paper["ratio"] == 1.0 and paper["successes_scored_below_0"] == 1
    assert 0 < calibrated["ratio"] < 1 and calibrated["held_out_successes"] == 6  # odd positions held out
    assert paper["false_trigger_rate"] > 0.5 > calibrated["false_trigger_rate"]
    assert calibrated["detected"] == 1 and calibrated["delay_mean"] > 0


def test_calibrate_refuses_a_confidence_without_a_rate(tmp_path):
    from lerobot_bgr_tools.cli import main

    argv = ["calibrate", "--base", "b", "--value", "v", "--env", "bgr_point", "--out", str(tmp_path / "c.json")]
    with pytest.raises(SystemExit, match="--confidence qualifies --target-false-trigger-rate: not with the quantile"):
        main([*argv, "--target-false-trigger-rate", "none", "--confidence", "0.9"])
    for bad in ("0", "1.5", "often"):
        with pytest.raises(SystemExit):
            main([*argv, "--target-false-trigger-rate", bad])
    from lerobot_bgr_tools.cli import build_parser

    args = build_parser("calibrate").parse_args(argv)
    assert args.target_false_trigger_rate == 0.1  # alpha by default: a stated rate, or a refusal that says why


@pytest.mark.parametrize("flag", [["--episodes", "32"], ["--seed", "7"], ["--horizon", "100"]])
def test_calibrate_with_rollouts_refuses_the_flags_the_recording_fixed(flag, tmp_path):
    """``lerobot-bgr calibrate --rollouts``: --episodes/--seed/--horizon are refused, even at their default value,
    before any checkpoint is read."""
    from lerobot_bgr_tools.cli import main

    argv = ["calibrate", "--base", "b", "--value", "v", "--env", "bgr_point", "--out", str(tmp_path / "c.json")]
    with pytest.raises(SystemExit, match=f"--rollouts uses the recording's own episodes: drop {flag[0]}"):
        main([*argv, "--rollouts", str(tmp_path), *flag])


def test_calibration_record_under_a_judge_rule_scores_only_the_judged_steps():
    """A success that stalls after its grasp (a re-grasp) is scored low under the paper's rule; under a judge
    rule that leaves post-grasp steps alone its score comes from the approach, and the ratio rises."""
    from types import SimpleNamespace

    from lerobot_bgr_tools.calibrate import calibration_record

    regrasp = rollout([1.0] * 40 + [0.05] * 20 + [1.0] * 30)  # pauses from step 40
    steady = rollout([0.9] * 90)
    outcomes = [SimpleNamespace(seed=s, success=True) for s in (0, 1)]
    monitor = {"k": 20, "n_std": 2.0, "expected_progress_per_step": RATE}
    before_grasp = [torch.arange(len(t)) < 35 for t in (regrasp, steady)]  # both grasp at step 35
    paper = calibration_record(outcomes, [regrasp, steady], monitor)
    judged = calibration_record(outcomes, [regrasp, steady], monitor, judged=before_grasp, judge="before_grasp")
    assert paper["judge"] == "always" and judged["judge"] == "before_grasp"
    assert judged["progress_ratio"] > paper["progress_ratio"]
    pairs = zip([regrasp, steady], before_grasp, strict=True)
    assert judged["per_rollout_min_ratio"] == [pytest.approx(min_progress_ratio(t, 20, 2.0, RATE, m)) for t, m in pairs]


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 80), st.sampled_from([0.05, 0.1, 0.2, 0.3]), st.sampled_from([0.5, 0.8, 0.9, 0.95]))
def test_training_conditional_rank_is_the_largest_whose_binomial_tail_stays_under_delta(n, alpha, confidence):
    """Brute force: P(Binomial(n, alpha) < j) summed term by term in exact fractions."""
    from fractions import Fraction

    from lerobot_bgr.calibration import conformal_rank

    a = Fraction(alpha)

    def tail(j):  # P(Binomial(n, alpha) < j)
        return sum(math.comb(n, i) * a**i * (1 - a) ** (n - i) for i in range(j))

    j = conformal_rank(n, alpha, confidence)
    assert 0 <= j <= n
    assert j == 0 or tail(j) <= 1 - Fraction(confidence) + Fraction(1, 10**12)
    assert j == n or tail(j + 1) > 1 - Fraction(confidence) - Fraction(1, 10**12)


def test_training_conditional_rate_holds_for_all_but_one_minus_confidence_of_calibrations():
    """A known answer: scores uniform on (0, 1), so a threshold's false-trigger rate is the threshold itself. Over
    many seeded calibration sets the marginal rule's rate averages at most alpha but exceeds it often; the
    training-conditional rule's exceeds it in at most 1 - confidence of them."""
    from lerobot_bgr.calibration import conformal_rank

    gen, n, alpha, confidence, draws = torch.Generator().manual_seed(0), 100, 0.1, 0.9, 4000
    scores = torch.rand(draws, n, generator=gen).sort(-1).values
    marginal = scores[:, conformal_rank(n, alpha) - 1]
    pac = scores[:, conformal_rank(n, alpha, confidence) - 1]
    assert float(marginal.mean()) <= alpha + 0.005 and float((marginal > alpha).float().mean()) > 0.3
    assert float((pac > alpha).float().mean()) <= (1 - confidence) + 0.015
    assert float(pac.mean()) > 0.5 * alpha  # not vacuous: still close to the target
