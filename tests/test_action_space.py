"""Action spaces: where a candidate chunk takes the robot (brute-force references), commands, grasps.

The step loop that skews on those points is tested in ``test_step_loop.py``."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_bgr.action_space import ActionSpace


def ee(kind="absolute_ee", **kw):
    defaults = dict(action_dim=4, state_dim=5, position=(0, 1, 2), state_position=(2, 3, 4), gripper=3, lift_axis=2)
    return ActionSpace(kind, **(defaults | kw))


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 6), st.floats(0.01, 2.0), st.lists(st.floats(-1, 1), min_size=3, max_size=3), st.integers(0, 10**6)
)
def test_delta_chunk_points_integrate_from_the_observed_position(horizon, scale, start, seed):
    gen = torch.Generator().manual_seed(seed)
    space = ee("delta_ee", delta_scale=scale)
    chunks = torch.randn(2, horizon, 4, generator=gen)
    observed = torch.tensor(start).expand(2, 3)
    points = space.chunk_points(chunks, observed)
    for i in range(2):  # brute force: one step at a time
        pos = observed[i].clone()
        for t in range(horizon):
            pos = pos + scale * chunks[i, t, :3]
            torch.testing.assert_close(points[i, t], pos, atol=1e-5, rtol=1e-5)


def test_absolute_and_joint_points_are_the_targets_themselves():
    chunks = torch.arange(24.0).reshape(1, 2, 3, 4)
    torch.testing.assert_close(ee().chunk_points(chunks, torch.zeros(1, 2, 3)), chunks[..., :3])
    joint = ActionSpace("joint_position", action_dim=4, state_dim=4, position=(0, 1, 2), state_position=(0, 1, 2))
    torch.testing.assert_close(joint.chunk_points(chunks, torch.zeros(1, 2, 3)), chunks[..., :3])


def test_commands_reach_a_target_in_each_convention():
    observed, target, hold = torch.tensor([[0.1, 0.2, 0.3]]), torch.tensor([[0.2, 0.2, 0.5]]), torch.full((1, 4), 7.0)
    absolute = ee().command(target, observed, hold, gripper=-1.0)
    torch.testing.assert_close(absolute, torch.tensor([[0.2, 0.2, 0.5, -1.0]]))
    delta = ee("delta_ee", delta_scale=0.05).command(target, observed, hold, gripper=1.0)
    torch.testing.assert_close(delta, torch.tensor([[2.0, 0.0, 4.0, 1.0]]))  # 0.1 m / 0.05 m per unit; 0 elsewhere


def test_bad_combinations_name_the_problem():
    with pytest.raises(ValueError, match="same length"):
        ee(state_position=(0, 1))
    with pytest.raises(ValueError, match="out of range for the 5-D state"):
        ee(state_position=(3, 4, 5))
    with pytest.raises(ValueError, match="only supported for absolute_ee"):
        ee("delta_ee", action_dim=7, rotation=(3, 6), gripper=6)
    with pytest.raises(ValueError, match="no lift axis"):
        ActionSpace(
            "joint_position", action_dim=3, state_dim=3, position=(0, 1, 2), state_position=(0, 1, 2), lift_axis=0
        )
    with pytest.raises(ValueError, match="gripper index 2 is also a position"):
        ee(gripper=2)
    with pytest.raises(ValueError, match="must be one of"):
        ee("velocity")


def test_a_policy_gripper_output_counts_as_a_grasp_only_past_the_threshold():
    """A diffusion policy never outputs exactly the open command: -0.97 is still open, +0.9 a grasp."""
    space = ee()
    actions = torch.tensor([[0, 0, 0, -1.0], [0, 0, 0, -0.97], [0, 0, 0, 0.1], [0, 0, 0, 0.9]])
    assert space.gripper_grasping(actions).tolist() == [False, False, True, True]
    assert ee(grasp_threshold=1.95).gripper_grasping(actions).tolist() == [False, False, False, False]
    assert space.gripper_closed(actions).tolist() == [False, True, True, True]  # the retract's exact test
    assert ee(gripper=None).gripper_grasping(actions[:, :3]) is None
    with pytest.raises(ValueError, match="grasp threshold must be a finite number > 0"):
        ee(grasp_threshold=0.0)


def test_the_default_grasp_threshold_is_half_the_demos_gripper_span():
    """SO-101's gripper command runs 1 (open) to 0 (closed): a fixed threshold of 1.0 counts a grasp only at or
    past exactly 0, and a policy's closed command hovering about 0 then reads as many grasps. The default is
    half the span the demos' gripper covers from open, whatever its units."""
    from lerobot_policy_bgr.bgr.geometry import ActionSpaceConfig

    so101 = ([-0.025] * 3 + [0.0], [0.025] * 3 + [1.0])
    robosuite = ([-1.0] * 4, [1.0] * 4)
    built = ActionSpaceConfig(type="delta_ee").build(4, 17, start_action=[0, 0, 0, 1.0], action_range=so101)
    assert (built.gripper_open, built.grasp_threshold) == (1.0, 0.5)
    franka = ActionSpaceConfig(type="absolute_ee").build(4, 5, start_action=[0, 0, 0, -1.0], action_range=robosuite)
    assert franka.grasp_threshold == 1.0
    given = ActionSpaceConfig(type="delta_ee", grasp_threshold=0.3).build(4, 17, action_range=so101)
    assert given.grasp_threshold == 0.3  # a declared threshold is kept
    assert ActionSpaceConfig(type="delta_ee").build(4, 17).grasp_threshold == 1.0  # no statistics: 1.0
    one_bad_range = ([0.0] * 3, [1.0] * 3)  # another layout's statistics: not a guide
    assert ActionSpaceConfig(type="delta_ee").build(4, 17, action_range=one_bad_range).grasp_threshold == 1.0

    # one grasp of a policy whose closed command wavers about 0: one rising edge at the derived threshold
    grip = torch.tensor([1.0, 0.98, 0.03, -0.01, 0.02, -0.02, 0.01, 0.97])
    actions = torch.zeros(len(grip), 4)
    actions[:, 3] = grip

    def closes(space):
        g = space.gripper_grasping(actions).int()
        return int((g[1:] > g[:-1]).sum() + g[0])

    assert closes(built) == 1
    fixed = ActionSpaceConfig(type="delta_ee", grasp_threshold=1.0).build(4, 17, start_action=[0, 0, 0, 1.0])
    assert closes(fixed) == 2  # the fixed 1.0 reads the wavering as two grasps
