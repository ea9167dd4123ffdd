"""Closed-loop recovery: it reaches home in every action space, on robots that lag or hide their targets,
and stops (and says why) when the robot cannot follow."""

import pytest
import torch

from lerobot_bgr.action_space import ActionSpace
from lerobot_bgr.closed_loop import ClosedLoopRecovery
from lerobot_bgr.recovery import ActionLayout, RetractRecovery

HOME = torch.tensor([0.0, 0.0, 1.0])


class LaggingArm:
    """Absolute end-effector targets, tracked with lag: each step covers ``gain`` of the remaining error,
    at most ``speed`` (an OSC-like controller); a wall at ``x >= wall`` stops it (state = [x, y, z, grip])."""

    def __init__(self, pos, gain=0.3, speed=0.03, wall=None):
        self.pos, self.gain, self.speed, self.wall, self.grip = torch.tensor(pos), gain, speed, wall, 1.0

    def state(self):
        return torch.cat([self.pos, torch.tensor([self.grip])]).unsqueeze(0)

    def track(self, target):
        step = self.gain * (target - self.pos)
        if step.norm() > self.speed:
            step = step * self.speed / step.norm()
        new = self.pos + step
        if self.wall is not None and new[0] < self.wall <= self.pos[0] + 1e-9:
            new[0] = self.wall  # cannot pass below x = wall
        self.pos = new

    def step_absolute(self, action):
        self.grip = float(action[3])
        self.track(action[:3])


class HiddenTargetArm(LaggingArm):
    """SO-101-like delta control: deltas accumulate into a hidden target that the arm tracks with lag."""

    def __init__(self, pos, scale, **kw):
        super().__init__(pos, **kw)
        self.scale, self.target = scale, torch.tensor(pos)

    def step_delta(self, action):
        self.grip = float(action[3])
        self.target = self.target + self.scale * action[:3]
        self.track(self.target)


def run(rec, arm, step, limit=300):
    """Drive env 0 until its recovery ends; returns the visited positions."""
    path = []
    for _ in range(limit):
        if not rec.active[0]:
            break
        step(rec.next_action([0], arm.state())[0])
        path.append(arm.pos.clone())
    return torch.stack(path)


def ee_space(kind, **kw):
    return ActionSpace(
        kind,
        action_dim=4,
        state_dim=4,
        position=(0, 1, 2),
        state_position=(0, 1, 2),
        gripper=3,
        lift_axis=2,
        gripper_open=1.0,
        **kw,
    )


def test_absolute_closed_loop_reaches_home_where_the_open_loop_plan_ends_short():
    start = [0.3, 0.2, 0.85]
    space = ee_space("absolute_ee")
    # the open-loop retract plays its 45 targets once; an arm slower than the plan is short of home at its end
    arm = LaggingArm(start, speed=0.008)
    open_loop = RetractRecovery(
        1, ActionLayout(action_dim=4, rotation=None, gripper=3, gripper_open=1.0), home_position=HOME.tolist()
    )
    open_loop.plan([0], arm.pos.unsqueeze(0), None, torch.tensor([True]))
    while open_loop.active[0]:
        arm.step_absolute(open_loop.next_action([0])[0])
    short = float((arm.pos - HOME).norm())
    assert short > 0.05
    arm = LaggingArm(start, speed=0.008)
    rec = ClosedLoopRecovery(1, space, home_position=HOME, lift_height=0.1, max_steps=300)
    rec.start([0], arm.state(), torch.tensor([[0.3, 0.2, 0.85, 0.0]]))  # gripper commanded closed
    path = run(rec, arm, arm.step_absolute)
    assert rec.outcomes[0] == "home" and float((arm.pos - HOME).norm()) < 0.02
    assert (path[:5] - torch.tensor(start)).norm(dim=-1).max() < 1e-6  # holds still while the gripper opens
    lifted = int((path[:, 2] > start[2] + 0.08).nonzero()[0])  # it rises first, then goes sideways
    assert (path[: lifted + 1, :2] - torch.tensor(start[:2])).norm(dim=-1).max() < 0.02
    assert arm.grip == 1.0


def test_delta_closed_loop_reaches_home_through_a_hidden_target():
    for scale in (1.0, 0.025):
        arm = HiddenTargetArm([0.25, -0.1, 0.9], scale)
        rec = ClosedLoopRecovery(1, ee_space("delta_ee", delta_scale=scale), home_position=HOME, max_steps=300)
        rec.start([0], arm.state(), torch.tensor([[0.0, 0.0, 0.0, 0.0]]))
        run(rec, arm, arm.step_delta)
        assert rec.outcomes[0] == "home", scale
        assert float((arm.pos - HOME).norm()) < 0.03, (scale, arm.pos)


def test_commands_are_bounded_and_a_barrier_aborts_the_recovery():
    """Home lies behind a wall at x = 0.2: the arm stops there, the loop notices and gives up early."""
    arm = LaggingArm([0.3, 0.0, 1.0], wall=0.2)
    rec = ClosedLoopRecovery(
        1,
        ee_space("absolute_ee"),
        home_position=HOME,
        lift_height=0.0,
        open_steps=0,
        max_step=0.02,
        max_tracking_error=0.015,
        tracking_patience=4,
        max_steps=200,
    )
    rec.start([0], arm.state(), None)
    targets = []
    for _ in range(200):
        if not rec.active[0]:
            break
        obs = arm.state()
        act = rec.next_action([0], obs)[0]
        targets.append((act[:3] - obs[0, :3]).norm())
        arm.step_absolute(act)
    assert rec.outcomes[0] == "blocked"
    assert max(targets) <= 0.02 + 1e-6  # never more than max_step from where the arm was
    assert len(targets) < 40  # long before the 200-step budget


def test_budget_runs_out_and_says_so():
    arm = LaggingArm([0.3, 0.0, 1.0], gain=0.05)
    rec = ClosedLoopRecovery(1, ee_space("absolute_ee"), home_position=HOME, max_steps=10, max_tracking_error=1.0)
    rec.start([0], arm.state(), None)
    run(rec, arm, arm.step_absolute)
    assert rec.outcomes[0] == "budget" and int(rec.steps_taken[0]) == 10


def test_joint_recovery_retraces_the_attempt_instead_of_cutting_across():
    """The attempt went around an obstacle (an L-shaped path); going home it retraces the L backwards."""
    space = ActionSpace("joint_position", action_dim=2, state_dim=2, position=(0, 1), state_position=(0, 1))
    rec = ClosedLoopRecovery(
        1,
        space,
        lift_height=0.0,
        open_steps=0,
        settle_steps=0,
        max_step=0.05,
        tolerance=0.02,
        max_tracking_error=0.5,
        max_steps=400,
    )
    attempt = [torch.tensor([0.0, 0.02 * i]) for i in range(51)] + [torch.tensor([0.02 * i, 1.0]) for i in range(51)]
    for q in attempt:
        rec.track(q.unsqueeze(0), [0])  # the first tracked state is the episode's home
    joints = attempt[-1].clone()
    rec.start([0], joints.unsqueeze(0), joints.unsqueeze(0))
    visited = []
    for _ in range(400):
        if not rec.active[0]:
            break
        target = rec.next_action([0], joints.unsqueeze(0))[0]
        joints = joints + 0.8 * (target - joints)  # a joint position controller with lag
        visited.append(joints.clone())
    visited = torch.stack(visited)
    assert rec.outcomes[0] == "home" and joints.norm() < 0.03
    # never inside the obstacle's corner region x > 0.3, y < 0.7 (a straight line home would cross it)
    assert not ((visited[:, 0] > 0.3) & (visited[:, 1] < 0.7)).any()


def test_home_defaults_to_where_the_episode_began_and_resets_per_episode():
    space = ee_space("absolute_ee")
    rec = ClosedLoopRecovery(2, space, lift_height=0.0, open_steps=0, settle_steps=0)
    rec.track(torch.tensor([[0.1, 0.0, 1.0, 1.0], [0.2, 0.0, 1.0, 1.0]]))
    rec.track(torch.tensor([[0.5, 0.0, 1.0, 1.0], [0.6, 0.0, 1.0, 1.0]]))
    torch.testing.assert_close(rec.home, torch.tensor([[0.1, 0.0, 1.0], [0.2, 0.0, 1.0]]))
    rec.cancel([1])
    rec.track(torch.tensor([[0.0, 0.0, 0.0, 0.0], [0.3, 0.1, 1.0, 1.0]]))
    torch.testing.assert_close(rec.home, torch.tensor([[0.1, 0.0, 1.0], [0.3, 0.1, 1.0]]))


def test_local_regrasp_lifts_above_the_failure_then_the_next_recovery_goes_home():
    """local_retries=1: the first recovery opens, lifts 5 cm over the failed grasp and stops there; the
    second goes all the way home; a new episode starts with a local one again."""
    space = ee_space("absolute_ee")
    rec = ClosedLoopRecovery(1, space, home_position=HOME, lift_height=0.1, local_retries=1, max_steps=300)
    grasp = [0.3, 0.2, 0.85]
    arm = LaggingArm(grasp)
    rec.start([0], arm.state(), torch.tensor([[*grasp, 0.0]]))  # gripper commanded closed
    path = run(rec, arm, arm.step_absolute)
    assert rec.outcomes[0] == "local"
    above = torch.tensor([0.3, 0.2, 0.90])
    assert float((arm.pos - above).norm()) < 0.02, arm.pos  # over the grasp, not home
    assert (path[:, :2] - torch.tensor(grasp[:2])).norm(dim=-1).max() < 0.02  # straight up only
    assert arm.grip == 1.0  # opened
    rec.start([0], arm.state(), torch.tensor([[*above.tolist(), 1.0]]))
    run(rec, arm, arm.step_absolute)
    assert rec.outcomes[0] == "home" and float((arm.pos - HOME).norm()) < 0.02
    rec.start([0], arm.state(), None)  # local again: the count restarts after a full recovery
    run(rec, arm, arm.step_absolute)
    assert rec.outcomes[0] == "local"
    rec.cancel([0])  # a new episode: local first
    arm = LaggingArm(grasp)
    rec.start([0], arm.state(), None)
    run(rec, arm, arm.step_absolute)
    assert rec.outcomes[0] == "local"


def test_local_regrasp_needs_a_lift_axis():
    space = ActionSpace("joint_position", action_dim=2, state_dim=2, position=(0, 1), state_position=(0, 1))
    with pytest.raises(ValueError, match="lift axis"):
        ClosedLoopRecovery(1, space, lift_height=0.0, local_retries=1)


def test_open_loop_local_regrasp_plans_lift_and_hold_only():
    """The open-loop retract with local_retries=1: local plan = open, lift 5 cm, hold (no home phase, same
    orientation); the next is the full retract home; a new episode starts local again."""
    layout = ActionLayout(action_dim=7)
    rec = RetractRecovery(
        1, layout, home_position=HOME.tolist(), home_rotation=[3.0, 0.0, 0.0], local_retries=1, settle_steps=5
    )
    pos, rot = torch.tensor([[0.3, 0.2, 0.85]]), torch.tensor([[2.9, 0.1, 0.0]])
    rec.plan([0], pos, rot, torch.tensor([True]))
    assert int(rec.remaining[0]) == rec.open_steps + rec.lift_steps + rec.settle_steps
    plan = torch.stack([rec.next_action([0])[0] for _ in range(int(rec.remaining[0]))])
    torch.testing.assert_close(plan[-1, :3], torch.tensor([0.3, 0.2, 0.90]))
    torch.testing.assert_close(plan[:, 3:6], rot.expand(len(plan), 3))
    assert (plan[:, :2] - pos[0, :2]).abs().max() < 1e-6 and (plan[:, 6] == -1.0).all()
    rec.plan([0], plan[-1:, :3], rot, torch.tensor([False]))
    full = torch.stack([rec.next_action([0])[0] for _ in range(int(rec.remaining[0]))])
    assert len(full) == rec.lift_steps + rec.home_steps + rec.settle_steps
    torch.testing.assert_close(full[-1, :3], HOME)
    rec.cancel([0])
    rec.plan([0], pos, rot, torch.tensor([True]))
    assert int(rec.remaining[0]) == rec.open_steps + rec.lift_steps + rec.settle_steps
