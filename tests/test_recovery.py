"""Retract recovery and the interval baseline."""

import math

import pytest
import torch

from lerobot_bgr import ActionLayout, IntervalRecovery, RetractRecovery
from lerobot_bgr.rotations import quat_to_rotvec, rotvec_to_quat


def drain(rec, env):
    out = []
    while rec.active[env]:
        out.append(rec.next_action([env])[0])
    return torch.stack(out)


def test_retract_opens_lifts_then_goes_home():
    home = (0.0, 0.0, 1.2)
    rec = RetractRecovery(
        2, lift_height=0.1, home_position=home, open_steps=3, lift_steps=4, home_steps=5, settle_steps=2
    )
    rec.plan([0, 1], torch.tensor([[0.1, 0.2, 0.9], [0.3, -0.1, 0.85]]), torch.zeros(2, 3), torch.tensor([True, False]))
    a0, a1 = drain(rec, 0), drain(rec, 1)
    assert len(a0) == 14 and len(a1) == 11  # env 1's gripper is already open: no open phase
    assert (a0[:, 6] == -1).all()  # gripper open throughout
    torch.testing.assert_close(a0[:3, :3], torch.tensor([[0.1, 0.2, 0.9]]).expand(3, 3))  # hold while opening
    torch.testing.assert_close(a0[6, :3], torch.tensor([0.1, 0.2, 1.0]))  # lifted by 0.1, same x/y
    assert (a0[3:7, 2].diff() > 0).all()
    torch.testing.assert_close(a0[-1, :3], torch.tensor(home))
    torch.testing.assert_close(a1[3, :3], torch.tensor([0.3, -0.1, 0.95]))
    torch.testing.assert_close(a1[-1, :3], torch.tensor(home))
    assert not rec.active.any()
    with pytest.raises(ValueError, match="not recovering"):
        rec.next_action([0])


def test_retract_interpolates_orientation_to_home():
    target = torch.tensor([3 * math.pi / 4, 0.0, 0.0])  # (pi itself has two rotation vectors)
    rec = RetractRecovery(1, home_rotation=target, open_steps=0, lift_steps=1, home_steps=4, settle_steps=1)
    start = torch.tensor([[math.pi / 2, 0.0, 0.0]])
    rec.plan([0], torch.zeros(1, 3), start)
    acts = drain(rec, 0)
    angles = [float(a[3]) for a in acts]
    assert angles[0] == pytest.approx(math.pi / 2)
    assert angles[1:5] == pytest.approx([math.pi / 2 + i * math.pi / 16 for i in range(1, 5)], abs=1e-5)
    assert angles[-1] == pytest.approx(3 * math.pi / 4, abs=1e-5)


def test_rotvec_quat_round_trip():
    rv = torch.randn(100, 3)
    rv = rv / rv.norm(dim=-1, keepdim=True) * torch.rand(100, 1) * 3.0
    torch.testing.assert_close(quat_to_rotvec(rotvec_to_quat(rv)), rv, atol=1e-5, rtol=1e-5)


def test_layout_without_rotation_and_bad_input():
    rec = RetractRecovery(1, ActionLayout(action_dim=3, rotation=None, gripper=None), home_position=(0, 0, 0))
    rec.plan([0], torch.tensor([[1.0, 1.0, 0.0]]))
    assert rec.next_action([0]).shape == (1, 3)
    with pytest.raises(ValueError, match="out of range"):
        ActionLayout(action_dim=4)
    with pytest.raises(ValueError, match="eef_rot is required"):
        RetractRecovery(1).plan([0], torch.zeros(1, 3))
    with pytest.raises(ValueError, match="NaN"):
        RetractRecovery(1).plan([0], torch.tensor([[float("nan"), 0, 0]]), torch.zeros(1, 3))


def test_interval_triggers_every_interval_steps_per_env():
    iv = IntervalRecovery(3, num_envs=2)
    trig = [iv.update(active=torch.tensor([True, t % 2 == 0])).tolist() for t in range(6)]
    assert [t[0] for t in trig] == [False, False, True, False, False, True]
    assert [t[1] for t in trig] == [False, False, False, False, True, False]
    iv.reset([0])
    assert iv.steps_in_attempt.tolist() == [0, 0]
    with pytest.raises(ValueError, match="interval"):
        IntervalRecovery(0)
