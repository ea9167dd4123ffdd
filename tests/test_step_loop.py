"""The step loop (Algorithm 1 one control step at a time): skew on the action space's points, the judge and avoid
rules, the attempt signals, how many candidates each env draws, and the values it asks for."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_bgr.action_space import ActionSpace
from lerobot_bgr.algorithm import BGRController
from lerobot_bgr.closed_loop import ClosedLoopRecovery
from lerobot_bgr.monitor import MonitorOptions, judge_mask
from lerobot_bgr.skew import SkewOptions, remember_mask
from lerobot_bgr.step_loop import BGRStepLoop, attempt_signals


def ee(kind="absolute_ee", **kw):
    defaults = dict(action_dim=4, state_dim=5, position=(0, 1, 2), state_position=(2, 3, 4), gripper=3, lift_axis=2)
    return ActionSpace(kind, **(defaults | kw))


def _loop(space, scale=None, num_samples=4, judge="always", obstruction_lag=None, mode="bgr", stride=1, **skew):
    rec = ClosedLoopRecovery(1, space, home_position=torch.zeros(space.position_dim), lift_height=0.0, open_steps=0)
    monitor = MonitorOptions(expected_progress_per_step=0.01, stride=stride)
    dim = space.position_dim
    ctrl = BGRController.from_mode(mode, 1, avoid_dim=dim, recovery=rec, monitor=monitor, interval_steps=5)
    return BGRStepLoop(
        ctrl, space, chunk_size=3, num_samples=num_samples, skew=SkewOptions(**skew), skew_scale=scale, judge=judge,
        obstruction_lag=obstruction_lag,
    )  # fmt: skip


def test_skew_ranks_delta_candidates_by_where_they_take_the_robot():
    """Read as positions, a chunk of +0.5 deltas lies on the failure point and a chunk of zeros far from it;
    integrated from where the robot is, the zeros stay at the failure and the +0.5 steps leave it."""
    failure, observed = torch.tensor([[0.5, 0.0, 0.0]]), torch.tensor([[0.45, 0.0, 0.0]])
    gen = torch.Generator().manual_seed(0)
    cands = 0.01 * torch.randn(4, 3, 3, generator=gen)
    cands[0], cands[2] = 0.0, torch.tensor([0.5, 0.0, 0.0])
    chosen = {}
    for kind in ("delta_ee", "absolute_ee"):
        loop = _loop(ee(kind, action_dim=3, state_dim=3, state_position=(0, 1, 2), gripper=None))
        loop.controller.memory.add(torch.tensor([0]), failure)
        out = loop.step(observed, torch.full((1, 50), 1 / 50), lambda ids, counts: cands)
        chosen[kind] = int(out.chosen[0])
    brute = []
    for c in cands:  # brute force: integrate the deltas step by step, min squared distance to the failure
        pos, best = observed[0].clone(), float("inf")
        for t in range(3):
            pos = pos + c[t]
            best = min(best, float(((pos - failure[0]) ** 2).sum()))
        brute.append(best)
    assert chosen["delta_ee"] == max(range(4), key=brute.__getitem__) == 2
    assert chosen["absolute_ee"] != 2  # the raw values would have sent it back to the failure


def test_joint_skew_divides_each_joint_by_its_scale():
    """Joint 0 moves 1 rad over its range of 2, joint 1 moves 0.5 rad over a range of 0.1: joint 1 decides."""
    space = ActionSpace("joint_position", action_dim=2, state_dim=2, position=(0, 1), state_position=(0, 1))
    cands = torch.stack([torch.tensor([[1.0, 0.0]] * 3), torch.tensor([[0.0, 0.5]] * 3)])
    picks = {}
    for scale in (None, (2.0, 0.1)):
        loop = _loop(space, scale, num_samples=2)
        point = torch.zeros(1, 2) / (1 if scale is None else torch.tensor(scale))
        loop.controller.memory.add(torch.tensor([0]), point)
        picks[scale] = int(loop.step(torch.zeros(1, 2), torch.full((1, 50), 0.02), lambda i, c: cands).chosen[0])
    assert picks == {None: 0, (2.0, 0.1): 1}


@pytest.mark.parametrize("points,want", [("chunk", 1), ("end", 0), ("heading", 0)])
def test_the_step_loop_judges_the_points_its_skew_config_names(points, want):
    """Candidate 0 passes by the failure and ends far from it; candidate 1 keeps off it but ends nearest it."""
    space = ActionSpace("absolute_ee", action_dim=2, state_dim=2, position=(0, 1), state_position=(0, 1))
    cands = torch.tensor([[[0.9, 0.0], [0.0, 0.0], [-1.0, 0.0]], [[0.0, 0.6], [0.4, 0.4], [0.8, 0.2]]])
    loop = _loop(space, num_samples=2, points=points)
    loop.controller.memory.add(torch.tensor([0]), torch.tensor([[1.0, 0.0]]))
    out = loop.step(torch.zeros(1, 2), torch.full((1, 50), 0.02), lambda i, c: cands)
    assert int(out.chosen[0]) == want
    torch.testing.assert_close(out.points, cands)  # what the loop reports is the whole chunk either way
    with pytest.raises(ValueError, match="skew.points must be one of chunk, end, heading"):
        _loop(space, points="path")


@pytest.mark.parametrize("min_distance,want", [(None, 2), (0.5, 1), (5.0, 2)])
def test_the_step_loop_passes_skew_min_distance_to_the_choice(min_distance, want):
    """Candidate 0 runs into the failure, 1 keeps 0.6 off it, 2 goes farthest: the paper takes 2, a 0.5 minimum
    distance the first that clears it (1), a minimum none clears the paper's again."""
    space = ActionSpace("absolute_ee", action_dim=2, state_dim=2, position=(0, 1), state_position=(0, 1))
    cands = torch.tensor([[[0.9, 0.0]] * 3, [[1.0, 0.6]] * 3, [[-1.0, 0.0]] * 3])
    loop = _loop(space, num_samples=3, min_distance=min_distance)
    loop.controller.memory.add(torch.tensor([0]), torch.tensor([[1.0, 0.0]]))
    out = loop.step(torch.zeros(1, 2), torch.full((1, 50), 0.02), lambda i, c: cands)
    assert int(out.chosen[0]) == want
    with pytest.raises(ValueError, match="min_distance must be > 0"):
        _loop(space, min_distance=-1.0)


def _attempt(loop, gripper: float, steps: int = 4) -> list:
    """Run one attempt whose chunks command ``gripper``, then one step whose value collapses (a trigger)."""
    cands = torch.tensor([[[0.0, 0.0, 0.0, gripper]] * 3] * 4)
    state = torch.zeros(1, 5)
    calm, drop = torch.zeros(1, 50), torch.zeros(1, 50)
    calm[0, 25], drop[0, 0] = 1.0, 1.0
    records = []
    for _ in range(steps):
        records += loop.step(state, calm, lambda i, c: cands[: int(c.sum())]).records
    while not loop.controller.recovering.any():
        records += loop.step(state, drop, lambda i, c: cands[: int(c.sum())]).records
    while loop.controller.recovering.any():
        records += loop.step(state, calm, lambda i, c: cands[: int(c.sum())]).records
    return records


@pytest.mark.parametrize("avoid,remembered", [("all", [1, 2]), ("before_grasp", [0, 1])])
def test_avoid_before_grasp_remembers_only_failures_of_attempts_that_had_not_grasped(avoid, remembered):
    """Beyond the paper (``skew.avoid``): an attempt that closed the gripper and failed is retried, not avoided;
    one cut before it grasped (a blocked approach) is remembered. The paper's rule remembers both."""
    loop = _loop(ee(), num_samples=4, avoid=avoid)
    counts, grasped = [], []
    for gripper in (0.9, -0.98):  # first a grasp that failed, then an approach that failed
        recs = _attempt(loop, gripper)
        trig = [r for r in recs if r.triggered]
        assert len(trig) == 1
        grasped.append(trig[0].grasped)
        counts.append(int(loop.controller.memory.counts[0]))
    assert grasped == [True, False]  # telemetry says so under either rule
    assert counts == remembered
    assert int(loop.controller.recoveries[0]) == 2  # an unremembered failure still recovers and counts


def test_avoid_rules_are_checked_when_the_loop_is_built():
    with pytest.raises(ValueError, match="skew.avoid must be one of all, before_grasp, obstructed"):
        _loop(ee(), avoid="never")
    with pytest.raises(ValueError, match="skew.avoid=before_grasp needs a gripper dim"):
        _loop(ee(gripper=None), avoid="before_grasp")
    with pytest.raises(ValueError, match="--policy.judge must be one of always, before_grasp"):
        _loop(ee(), judge="sometimes")
    with pytest.raises(ValueError, match="judge=before_grasp needs a gripper dim"):
        _loop(ee(gripper=None), judge="before_grasp")


def test_judge_before_grasp_leaves_an_attempt_that_grasped_to_the_base():
    """Beyond the paper (``judge``): once an attempt commands a grasp the test stops judging it, so a value
    collapse after the grasp does not trigger; the next attempt (after a trigger before any grasp) is judged
    afresh. The paper's rule triggers on both."""
    cands = {g: torch.tensor([[[0.0, 0.0, 0.0, g]] * 3] * 4) for g in (0.9, -0.98)}
    state, calm, drop = torch.zeros(1, 5), torch.zeros(1, 50), torch.zeros(1, 50)
    calm[0, 25], drop[0, 0] = 1.0, 1.0
    for judge, want in (("always", 1), ("before_grasp", 0)):
        loop = _loop(ee(), num_samples=4, judge=judge)
        for _ in range(4):
            loop.step(state, calm, lambda i, c: cands[0.9][: int(c.sum())])
        fired = sum(
            bool(loop.step(state, drop, lambda i, c: cands[0.9][: int(c.sum())]).triggered[0]) for _ in range(30)
        )
        assert fired == want
    loop = _loop(ee(), num_samples=4, judge="before_grasp")
    recs = _attempt(loop, -0.98)  # never grasps: judged, triggers, recovers
    assert sum(r.triggered for r in recs) == 1 and not loop.attempt_grasped[0]


@pytest.mark.parametrize("kind,command,want", [("absolute_ee", 0.5, 0.5), ("delta_ee", 0.1, 0.1)])
def test_telemetry_reports_how_far_a_held_robot_lags_its_commands(kind, command, want):
    """A robot that stays put while the policy commands x = 0.5 (absolute) or +0.1 per step (delta) lags by
    0.5 / 0.1 — reported at the trigger for the attempt, and measured afresh after the recovery."""
    loop = _loop(ee(kind), num_samples=1)
    cands = torch.tensor([[[command, 0.0, 0.0, -1.0]] * 3])
    state, calm, drop = torch.zeros(1, 5), torch.zeros(1, 50), torch.zeros(1, 50)
    calm[0, 25], drop[0, 0] = 1.0, 1.0
    records = [loop.step(state, calm, lambda i, c: cands).records[0] for _ in range(4)]
    assert records[0].attempt_lag == 0.0  # nothing commanded yet
    while not loop.controller.recovering.any():
        records.append(loop.step(state, drop, lambda i, c: cands).records[0])
    assert records[-1].triggered and records[-1].attempt_lag == pytest.approx(want)
    assert float(loop.attempt_lag[0]) == 0.0  # the next attempt starts from nothing


@pytest.mark.parametrize("command,remembered", [(0.0, 0), (0.5, 1)])
def test_avoid_obstructed_remembers_only_attempts_that_lagged_their_commands(command, remembered):
    """Beyond the paper (``skew.avoid=obstructed``): a robot held in place while commanded 0.5 away was
    obstructed (remembered); one that followed its commands failed some other way (retried, not avoided)."""
    loop = _loop(ee(), num_samples=4, avoid="obstructed", obstruction_lag=0.1)
    cands = torch.tensor([[[command, 0.0, 0.0, -1.0]] * 3] * 4)
    state, calm, drop = torch.zeros(1, 5), torch.zeros(1, 50), torch.zeros(1, 50)
    calm[0, 25], drop[0, 0] = 1.0, 1.0
    for _ in range(4):
        loop.step(state, calm, lambda i, c: cands[: int(c.sum())])
    while not loop.controller.recovering.any():
        loop.step(state, drop, lambda i, c: cands[: int(c.sum())])
    assert int(loop.controller.memory.counts[0]) == remembered and int(loop.controller.recoveries[0]) == 1
    with pytest.raises(ValueError, match="avoid=obstructed needs --policy.action_space.obstruction_lag > 0"):
        _loop(ee(), avoid="obstructed")


@pytest.mark.parametrize("command,fires", [(0.0, False), (0.5, True)])
def test_judge_before_grasp_or_obstructed_judges_a_grasp_only_while_the_robot_is_held_back(command, fires):
    """After a grasp, the test may trigger only once the robot lags its commands (held by a barrier): a held
    attempt whose value collapses is cut; one that follows its commands is left to the base."""
    loop = _loop(ee(), num_samples=4, judge="before_grasp_or_obstructed", obstruction_lag=0.1)
    cands = torch.tensor([[[command, 0.0, 0.0, 0.9]] * 3] * 4)  # grasping from the first step
    state, calm, drop = torch.zeros(1, 5), torch.zeros(1, 50), torch.zeros(1, 50)
    calm[0, 25], drop[0, 0] = 1.0, 1.0
    for _ in range(4):
        loop.step(state, calm, lambda i, c: cands[: int(c.sum())])
    fired = any(bool(loop.step(state, drop, lambda i, c: cands[: int(c.sum())]).triggered[0]) for _ in range(30))
    assert fired == fires
    with pytest.raises(ValueError, match="judge=before_grasp_or_obstructed needs --policy.action_space.obstruction"):
        _loop(ee(), judge="before_grasp_or_obstructed")


@settings(max_examples=25, deadline=None)
@given(st.sampled_from(["absolute_ee", "delta_ee"]), st.integers(1, 14), st.integers(0, 10**6))
def test_attempt_signals_of_a_recorded_rollout_are_what_the_loop_judged_it_with(kind, steps, seed):
    """Calibrating from recorded rollouts needs the grasp and lag signals the live loop had at each step:
    replay a random base rollout through the loop (value calm, no trigger) and compare step by step."""
    gen = torch.Generator().manual_seed(seed)
    space = ee(kind, delta_scale=0.05)
    actions = torch.randn(steps, 4, generator=gen)
    actions[:, 3] = torch.where(torch.rand(steps, generator=gen) < 0.2, 0.9, -0.97)
    states = torch.randn(steps, 5, generator=gen) * 0.1
    loop = _loop(space, num_samples=1)
    calm = torch.zeros(1, 50)
    calm[0, 25] = 1.0
    length = -(-steps // 3) * 3  # the loop asks for a 3-step chunk every 3 steps
    padded = torch.cat([actions, actions[-1:].repeat(length - steps, 1)])
    chunks = iter(padded.reshape(-1, 1, 3, 4))
    records, executed = [], []
    for t in range(steps):
        out = loop.step(states[t : t + 1], calm, lambda i, c: next(chunks))
        records += out.records
        executed.append(out.actions[0])
    torch.testing.assert_close(torch.stack(executed), actions)  # the loop ran the recorded rollout
    grasped, lag = attempt_signals(space, actions, states)
    assert [r.grasped for r in records] == grasped.tolist()
    torch.testing.assert_close(torch.tensor([r.attempt_lag for r in records]), lag, atol=1e-5, rtol=1e-5)


def test_judge_and_remember_masks_follow_their_rules():
    grasped, lag = torch.tensor([False, True, True, False]), torch.tensor([0.0, 0.0, 0.2, 0.2])
    assert judge_mask("always", grasped, lag, None) is None and remember_mask("all", grasped, lag, None) is None
    assert judge_mask("before_grasp", grasped, lag, None).tolist() == [True, False, False, True]
    assert judge_mask("before_grasp_or_obstructed", grasped, lag, 0.1).tolist() == [True, False, True, True]
    assert remember_mask("before_grasp", grasped, lag, None).tolist() == [True, False, False, True]
    assert remember_mask("obstructed", grasped, lag, 0.1).tolist() == [False, False, True, True]
    with pytest.raises(ValueError, match="--policy.judge must be one of"):
        judge_mask("sometimes", grasped, lag, None)
    with pytest.raises(ValueError, match="--policy.skew.avoid must be one of"):
        remember_mask("sometimes", grasped, lag, None)


@pytest.mark.parametrize("first_chunks,want", [(None, [4, 4, 4, 4]), (2, [4, 4, 1, 1])])
def test_skew_first_chunks_skews_only_the_first_chunks_of_each_attempt(first_chunks, want):
    """Beyond the paper (``skew.first_chunks``): after each recovery only an attempt's first chunks draw N
    candidates, the rest one, as the base would; the count starts afresh with every attempt. The paper's
    loop draws N for every chunk once a failure is remembered."""
    loop = _loop(ee(), num_samples=4, first_chunks=first_chunks)
    cands = torch.tensor([[[0.0, 0.0, 0.0, -1.0]] * 3] * 4)
    state, calm, drop = torch.zeros(1, 5), torch.zeros(1, 50), torch.zeros(1, 50)
    calm[0, 25], drop[0, 0] = 1.0, 1.0

    def attempt_counts() -> list[int]:
        """Recover from a trigger, then the chunk counts of the next four chunks of the attempt."""
        while not loop.controller.recovering.any():
            loop.step(state, drop, lambda i, c: cands[: int(c.sum())])
        while loop.controller.recovering.any():
            loop.step(state, calm, lambda i, c: cands[: int(c.sum())])
        counts = []
        while len(counts) < 4:
            out = loop.step(state, calm, lambda i, c: cands[: int(c.sum())])
            counts += out.counts.tolist()
        return counts

    first = [int(loop.step(state, calm, lambda i, c: cands[: int(c.sum())]).counts.sum()) for _ in range(6)]
    assert first == [1, 0, 0, 1, 0, 0]  # no failure yet: the base's own draw, one per chunk of 3 steps
    assert attempt_counts() == want
    assert attempt_counts() == want  # the second attempt is counted from its own start
    with pytest.raises(ValueError, match="first_chunks must be >= 1"):
        _loop(ee(), first_chunks=0)


@pytest.mark.parametrize("mode,stride,want", [("bgr", 1, [1] * 6), ("bgr", 2, [1, 0] * 3), ("interval", 1, [0] * 6)])
def test_the_loop_asks_for_values_only_where_its_controller_reads_them(mode, stride, want):
    """The stride stays in the core: the loop hands ``values`` the due mask; the interval baseline reads none."""
    loop = _loop(ee(), num_samples=4, mode=mode, stride=stride)
    cands = torch.tensor([[[0.0, 0.0, 0.0, -1.0]] * 3] * 4)
    calm = torch.zeros(1, 50)
    calm[0, 25] = 1.0
    asked = []

    def values(due):
        asked.append(int(due.sum()))
        return calm if due.any() else None

    for _ in range(6):
        loop.step(torch.zeros(1, 5), values, lambda i, c: cands[: int(c.sum())])
    assert asked == want
    assert (loop.last_value_probs is None) == (want[-1] == 0)


def test_num_candidates_is_n_only_for_an_env_with_a_remembered_failure():
    """Two envs, one with a failure: it draws N, the other one; ``bgr_no_skew`` draws one for both."""
    space = ee()
    for mode, want in (("bgr", [4, 1]), ("bgr_no_skew", [1, 1])):
        rec = ClosedLoopRecovery(2, space, home_position=torch.zeros(3), lift_height=0.0, open_steps=0)
        monitor = MonitorOptions(expected_progress_per_step=0.01)
        ctrl = BGRController.from_mode(mode, 2, avoid_dim=3, recovery=rec, monitor=monitor)
        loop = BGRStepLoop(ctrl, space, chunk_size=3, num_samples=4)
        ctrl.memory.add(torch.tensor([0]), torch.zeros(1, 3))
        assert loop.num_candidates(torch.tensor([0, 1])).tolist() == want


def test_a_judge_rule_gates_the_interval_baseline_too():
    """One trigger interface: ``judge=before_grasp`` keeps the interval from cutting an attempt that grasped."""
    for gripper, want in ((-0.98, True), (0.9, False)):
        loop = _loop(ee(), mode="interval", judge="before_grasp")
        chunk = torch.tensor([[[0.0, 0.0, 0.0, gripper]] * 3])
        fired = any(bool(loop.step(torch.zeros(1, 5), None, lambda i, c, x=chunk: x).triggered[0]) for _ in range(8))
        assert fired == want


def test_the_open_loop_retract_starts_from_the_observed_state_like_the_closed_loop():
    """The loop starts either recovery the same way (observed state, last action): the retract reads the
    observed position through the action space and lifts from there."""
    from lerobot_bgr.recovery import RetractRecovery

    space = ActionSpace("absolute_ee", action_dim=4, state_dim=3, position=(0, 1, 2), state_position=(0, 1, 2),
                        gripper=3, lift_axis=2)  # fmt: skip
    rec = RetractRecovery.for_space(1, space, home_position=None, open_steps=0, lift_steps=2, home_steps=1,
                                    settle_steps=0)  # fmt: skip
    ctrl = BGRController(1, trigger=None, recovery=rec, avoid_dim=3, skew=False)
    loop = BGRStepLoop(ctrl, space, chunk_size=3, num_samples=1)
    rec.start([0], torch.tensor([[0.1, 0.2, 0.3]]), torch.tensor([[0.0, 0.0, 0.0, -1.0]]))
    out = loop.step(torch.tensor([[0.1, 0.2, 0.3]]), None, lambda i, c: None)
    assert out.recovering[0]
    torch.testing.assert_close(out.actions[0, :3], torch.tensor([0.1, 0.2, 0.35]))  # half of the 0.1 m lift
    with pytest.raises(ValueError, match="closed-loop recovery"):
        RetractRecovery.for_space(1, ee("delta_ee"))


def test_judge_never_scores_every_step_and_acts_as_the_base():
    """``--policy.judge=never`` (a shadow run): under a value collapse the paper's rule triggers and recovers; this
    one never does, so its actions are the base's step for step, while its records show the bound falling below
    the threshold where the paper's rule fired."""
    cands = torch.tensor([[[0.1, 0.0, 0.0, -1.0]] * 3])
    calm, drop = torch.zeros(1, 50), torch.zeros(1, 50)
    calm[0, 25], drop[0, 0] = 1.0, 1.0
    values = [calm] * 4 + [drop] * 30
    runs = {}
    for mode, judge in (("base", "always"), ("bgr", "always"), ("bgr", "never")):
        loop = _loop(ee(), num_samples=1, mode=mode, judge=judge)
        outs = [loop.step(torch.zeros(1, 5), v, lambda i, c: cands) for v in values]
        runs[mode, judge] = outs
    paper, shadow, base = runs["bgr", "always"], runs["bgr", "never"], runs["base", "always"]
    fired = [t for t, o in enumerate(paper) if o.triggered[0]]
    assert fired and not any(o.triggered[0] or o.recovering[0] for o in shadow)
    torch.testing.assert_close(torch.stack([o.actions for o in shadow]), torch.stack([o.actions for o in base]))
    would = [t for t, o in enumerate(shadow) if o.records[0].delta_upper_bound < o.records[0].threshold]
    assert would[0] == fired[0]
