"""The base-quality gate on rollouts with known answers: which successes the monitor cuts, which failures it
catches and how fast, single-attempt success, and the verdict."""

from types import SimpleNamespace

import pytest
from conftest import gaussian_bins

from lerobot_bgr.calibration import first_trigger
from lerobot_bgr_tools.base_gate import GATE, gate_label, gate_metrics

T = 100  # expert length: progress 1/T per step
MONITOR = {"k": 20, "n_std": 2.0, "expected_progress_per_step": 1 / T, "progress_ratio": 1.0, "num_bins": 50}


def steady(n, pace=1.0, start=0.0):
    """Value distributions of a rollout that gains ``pace`` x the expert's progress per step for ``n`` steps."""
    return gaussian_bins([min(1.0, start + pace * t / T) for t in range(n)], std_bins=1.0)


def stalled(n, at):
    """Expert pace until step ``at``, then no progress at all."""
    return gaussian_bins([min(at, t) / T for t in range(n)], std_bins=1.0)


def episode(seed, success, steps, closes=1, onset=None):
    return SimpleNamespace(
        seed=seed, success=success, policy_steps=steps, gripper_closes=closes, first_failure_step=onset
    )


def test_the_gate_counts_cuts_catches_delays_and_single_attempts():
    train = [
        (episode(0, True, 95), steady(95)),  # an expert-paced success: not cut
        (episode(1, True, 95, closes=2), steady(95)),  # a success with a re-grasp: not single-attempt
        (episode(2, True, 95), stalled(95, 30)),  # a success that stalled 65 steps: the monitor cuts it
        (episode(3, False, 100, closes=3), stalled(100, 10)),  # a failure on train
    ]
    test = [
        (episode(10, False, 120, onset=40), stalled(120, 40)),  # stalls at its onset: caught k steps later
        (episode(11, False, 120, onset=40), steady(120, pace=1.0)),  # the value keeps rising: missed
        (episode(12, True, 90), steady(90)),  # a test success
        (episode(13, False, 120), stalled(120, 20)),  # a failure the env never flagged
    ]
    g = gate_metrics(
        [o for o, _ in train], [t for _, t in train], [o for o, _ in test], [t for _, t in test], MONITOR,
        expert_mean_length=T,
    )  # fmt: skip
    assert g["success"] == 0.75
    assert g["single_attempt_success"] == 0.5  # seeds 0 and 2 of 4 episodes
    assert g["mean_steps_to_success"] == 95 and g["steps_vs_expert"] == 0.95
    assert g["cut_seeds"] == [2] and g["successes_cut"] == pytest.approx(1 / 3)
    assert g["failing_flagged"] == 2 and g["failing_unflagged"] == 1
    delay = first_trigger(test[0][1], MONITOR, start=40) - 40
    assert 0 < delay <= GATE.within
    assert g["failures_caught"] == 0.5 and g["mean_detection_delay"] == delay and g["missed_seeds"] == [11]
    assert g["test_success"] == 0.25
    assert not g["passed"]
    failed = " ".join(g["failed"])
    for check in ("success", "single_attempt_success", "successes_cut", "failures_caught"):
        assert check in failed
    assert gate_label(g).startswith("base below the gate")


def test_a_competent_base_passes_and_a_late_catch_does_not_count():
    train = [(episode(i, True, 95), steady(95)) for i in range(10)]
    test = [(episode(20 + i, False, 150, onset=50), stalled(150, 50)) for i in range(5)]
    args = ([o for o, _ in train], [t for _, t in train], [o for o, _ in test], [t for _, t in test], MONITOR)
    g = gate_metrics(*args, expert_mean_length=T)
    assert g["passed"] and g["failed"] == [] and gate_label(g) == ""
    assert g["failures_caught"] == 1.0 and g["successes_cut"] == 0.0
    # the same catches, but the gate asks for them sooner than the monitor can (k = 20 steps of stall)
    from lerobot_bgr_tools.base_gate import GateThresholds

    strict = gate_metrics(*args, expert_mean_length=T, thresholds=GateThresholds(within=5))
    assert strict["failures_caught"] == 0.0 and not strict["passed"]


def test_a_judge_mask_stops_the_replay_from_cutting_outside_it():
    trace = stalled(95, 30)
    train = [episode(0, True, 95)]
    test = [episode(1, False, 120, onset=40)]
    none = [False] * 95
    g = gate_metrics(train, [trace], test, [stalled(120, 40)], MONITOR, expert_mean_length=T,
                     train_judged=[none], test_judged=[None])  # fmt: skip
    assert g["successes_cut"] == 0.0


def test_nothing_to_measure_fails_the_gate_and_bad_input_is_named():
    train = [episode(0, False, 100)]
    test = [episode(1, True, 90)]
    g = gate_metrics(train, [stalled(100, 10)], test, [steady(90)], MONITOR, expert_mean_length=T)
    assert not g["passed"]
    assert any("nothing to measure" in f for f in g["failed"])
    with pytest.raises(ValueError, match="one value trace per episode"):
        gate_metrics(train, [], test, [steady(90)], MONITOR, expert_mean_length=T)
    with pytest.raises(ValueError, match="expert_mean_length"):
        gate_metrics(train, [steady(90)], test, [steady(90)], MONITOR, expert_mean_length=0)
