"""Algorithm 1 (BGRController) on the synthetic point world, and its bookkeeping."""

import pytest
import torch
from conftest import gaussian_bins

from lerobot_bgr import ActionSpace, BGRController, MonitorOptions, RetractRecovery
from lerobot_bgr.synthetic import PointWorld, run_episode

# 7-D absolute end-effector actions over a state that holds the position only
SPACE = ActionSpace(
    "absolute_ee", action_dim=7, state_dim=3, position=(0, 1, 2), state_position=(0, 1, 2), rotation=(3, 6),
    gripper=6, lift_axis=2,
)  # fmt: skip


def make(mode, num_envs=2, max_recoveries=20):
    rec = RetractRecovery.for_space(num_envs, SPACE, open_steps=1, lift_steps=2, home_steps=2, settle_steps=0)
    monitor = MonitorOptions(expected_progress_per_step=0.01, k=10, max_recoveries=max_recoveries)
    return BGRController.from_mode(mode, num_envs, avoid_dim=3, recovery=rec, monitor=monitor, interval_steps=7)


def test_trigger_starts_recovery_and_remembers_failure_only_for_that_env():
    ctrl = make("bgr")
    pos = torch.tensor([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    for step in range(11):
        trig = ctrl.observe(gaussian_bins([0.2, 0.02 * step]), pos, pos)
    assert trig.tolist() == [True, False]
    assert ctrl.recovering.tolist() == [True, False]
    torch.testing.assert_close(ctrl.memory.env_points(0), pos[:1])
    assert ctrl.memory.counts.tolist() == [1, 0]
    assert ctrl.has_failures([0, 1]).tolist() == [True, False]
    # while env 0 recovers it is not judged; env 1 keeps going
    before = ctrl.trigger.steps_in_attempt.tolist()
    ctrl.observe(gaussian_bins([0.2, 0.3]), pos, pos)
    assert ctrl.trigger.steps_in_attempt.tolist() == [before[0], before[1] + 1]
    assert ctrl.recovery.next_action([0]).shape == (1, 7)
    ctrl.reset([0])
    assert ctrl.memory.counts.tolist() == [0, 0] and ctrl.recoveries.tolist() == [0, 0]


def test_no_skew_and_interval_never_remember():
    for mode in ("bgr_no_skew", "interval"):
        ctrl = make(mode)
        pos = torch.zeros(2, 3)
        n = 0
        for _ in range(30):
            n += int(ctrl.observe(gaussian_bins([0.2, 0.2]), pos, pos).sum())
            for e in ctrl.recovering.nonzero().flatten().tolist():
                ctrl.recovery.next_action([e])
        assert n > 0 and ctrl.memory.counts.sum() == 0
        assert ctrl.has_failures([0, 1]).tolist() == [False, False]


def test_max_recoveries_caps_triggers():
    ctrl = make("bgr", num_envs=1, max_recoveries=2)
    pos = torch.zeros(1, 3)
    for _ in range(200):
        ctrl.observe(gaussian_bins([0.5]), pos, pos)
        if ctrl.recovering[0]:
            ctrl.recovery.next_action([0])
    assert ctrl.recoveries.tolist() == [2]


def test_base_mode_has_no_trigger_and_bad_modes_raise():
    ctrl = make("base")
    assert not ctrl.observe(None, torch.zeros(2, 3), torch.zeros(2, 3)).any()
    with pytest.raises(ValueError, match="unknown mode"):
        make("nope")
    with pytest.raises(ValueError, match="value_probs is required"):
        make("bgr").observe(None, torch.zeros(2, 3), torch.zeros(2, 3))


def test_matched_seeds_bgr_beats_ablations_on_point_world():
    """The paper's ordering on the HiP-MDP in miniature: base < interval, bgr_no_skew < bgr."""
    world, seeds = PointWorld(), range(40)
    rate = {
        m: sum(run_episode(world, m, s).success for s in seeds) / len(seeds)
        for m in ("base", "interval", "bgr_no_skew", "bgr")
    }
    assert rate["bgr"] >= rate["base"] + 0.4
    assert rate["bgr"] > rate["interval"] and rate["bgr"] > rate["bgr_no_skew"]
    # matched pairs: the same seed gives the same episode
    a, b = run_episode(world, "bgr", 3), run_episode(world, "bgr", 3)
    assert a.steps == b.steps and a.trigger_steps == b.trigger_steps
