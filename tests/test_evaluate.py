"""`evaluate` reads what BGR did from the StepRecord stream only: a scripted policy with nothing but
``select_action`` / ``reset`` / ``telemetry`` gets its triggers, recovery steps, delays and points counted."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from lerobot_bgr.telemetry import StepRecord
from lerobot_bgr_tools.evaluate import evaluate, step_records


class LineEnv(gym.Env):
    """A point moving +1 per step along x; the attempt is flagged as failing from step ``fail_at`` on, and the
    episode succeeds at step ``succeed_at`` (never when None)."""

    observation_space = gym.spaces.Dict({"agent_pos": gym.spaces.Box(-1e3, 1e3, (2,), np.float32)})
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)

    def __init__(self, fail_at: int, succeed_at: int | None):
        self.fail_at, self.succeed_at = fail_at, succeed_at

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return {"agent_pos": np.zeros(2, np.float32)}, {}

    def step(self, action):
        self.t += 1
        info = {"is_success": self.t == self.succeed_at, "failure": self.t >= self.fail_at}
        return {"agent_pos": np.array([self.t, 0], np.float32)}, 0.0, False, False, info


class ScriptedPolicy:
    """Triggers at the listed steps and recovers for ``recovery`` steps after each; keeps records like bgr's."""

    def __init__(self, trigger_at: set[int], recovery: int, grasped_at: set[int] = frozenset()):
        self.trigger_at, self.recovery, self.grasped_at = trigger_at, recovery, grasped_at
        self.telemetry: list[StepRecord] = []

    def reset(self):
        self.telemetry, self.t, self.left = [], 0, 0

    def select_action(self, batch):
        n = batch["observation.state"].shape[0]
        triggered = self.t in self.trigger_at
        if triggered:
            self.left = self.recovery + 1  # the trigger step is a recovery step
        recovering = self.left > 0
        self.left -= recovering
        for i in range(n):
            pos = tuple(float(x) for x in batch["observation.state"][i])
            grasped = self.t in self.grasped_at
            self.telemetry.append(
                StepRecord(i, self.t, 0.5, 0.0, 0.1, triggered, recovering, position=pos, grasped=grasped)
            )
        self.t += 1
        return torch.zeros(n, 2)


def run(policy, **env_kw):
    return evaluate(policy, lambda b: b, lambda a: a, lambda: LineEnv(**env_kw), [0], horizon=30, batch_size=1)[0]


def test_triggers_delays_and_policy_steps_come_from_the_records():
    # the env flags every state from step 5 on; triggers at steps 8 and 20, each followed by 5 recovery steps
    out = run(ScriptedPolicy({8, 20}, recovery=4), fail_at=5, succeed_at=None)
    assert out.trigger_steps == [8, 20] and out.recoveries == 2
    # the first attempt fails from state 5 -> delay 3; recovery steps 8..12 start no failure; the second attempt's
    # first policy action (step 13) leads to flagged state 14 -> delay 6
    assert out.detection_delays == [3, 6] and out.unflagged_triggers == 0
    assert out.first_failure_step == 5
    assert out.attempt_points == [[8.0, 0.0], [20.0, 0.0]]  # the positions judged at the triggers
    assert out.attempt_flagged == [True, True] and out.attempt_grasped == [False, False]
    assert out.policy_steps == 30 and out.steps == 30 + 2 * 5  # horizon counts policy steps only


def test_a_trigger_before_any_flagged_failure_is_unflagged_and_success_ends_the_episode():
    out = run(ScriptedPolicy({2}, recovery=1), fail_at=100, succeed_at=10)
    assert out.success and out.steps == 10 and out.policy_steps == 8
    assert out.unflagged_triggers == 1 and out.detection_delays == []
    assert out.attempt_flagged == [False]
    assert out.success_point == [9.0, 0.0]  # the position judged at the step that succeeded


def test_each_trigger_says_whether_its_attempt_had_grasped():
    out = run(ScriptedPolicy({8, 20}, recovery=4, grasped_at={20}), fail_at=100, succeed_at=None)
    assert out.attempt_grasped == [False, True] and out.attempt_flagged == [False, False]


def test_a_policy_without_telemetry_counts_no_triggers():
    class Plain:
        def reset(self):
            pass

        def select_action(self, batch):
            return torch.zeros(batch["observation.state"].shape[0], 2)

    out = run(Plain(), fail_at=3, succeed_at=None)
    assert out.recoveries == 0 and out.policy_steps == 30 and out.attempt_points == [] and out.success_point is None


def test_a_record_stream_that_skips_an_env_is_an_error():
    class Short:
        telemetry = [StepRecord(0, 0, 0.5, 0.0, 0.1, False, False)]

    with pytest.raises(ValueError, match="one step record per env"):
        step_records(Short(), 0, 2)


def test_gripper_closes_count_the_policys_grasps_not_the_recoverys():
    from types import SimpleNamespace

    class Gripping(ScriptedPolicy):
        """Commands a grasp (gripper dim 1) at the listed steps and open elsewhere."""

        action_space = SimpleNamespace(gripper_grasping=lambda a: a[:, 1] >= 0.5)

        def __init__(self, grasp_steps, **kw):
            super().__init__(**kw)
            self.grasp_steps = grasp_steps

        def select_action(self, batch):
            t = self.t
            action = super().select_action(batch)
            action[:, 1] = float(t in self.grasp_steps)
            return action

    # grasps held over steps 2-4 (one close), re-closed at 6 (a second); the trigger at 10 starts a recovery
    # (steps 10-13) whose close at 12 is the recovery's, then the policy closes again at 16 (a third)
    policy = Gripping({2, 3, 4, 6, 12, 16}, trigger_at={10}, recovery=3)
    out = run(policy, fail_at=100, succeed_at=None)
    assert out.gripper_closes == 3
    out = run(Gripping(set(), trigger_at=set(), recovery=0), fail_at=100, succeed_at=None)
    assert out.gripper_closes == 0
