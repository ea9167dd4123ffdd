"""gymnasium-robotics' FetchPickAndPlace (unmodified) as ``bgr_fetch``: each quirk the wrapper smooths, and
the hidden wall (bgr on it end to end: tests/test_peer_envs.py)."""

import numpy as np
import pytest

from lerobot_bgr_envs.fetch import MAX_DELTA, MIN_CARRY, FetchExpert, FetchPickPlaceEnv


def rollout(env, expert, steps=150):
    touched, info = False, {}
    for _ in range(steps):
        _, _, _, _, info = env.step(expert.act())
        touched |= info["failure"]
        if info["is_success"]:
            break
    return info["is_success"], touched


def test_goal_dict_becomes_lerobot_state_with_the_gripper_first():
    env = FetchPickPlaceEnv()
    obs, info = env.reset(seed=0)
    assert obs["agent_pos"].shape == (10,) and obs["environment_state"].shape == (9,)
    np.testing.assert_allclose(obs["agent_pos"][:3], env.grip_pos, rtol=1e-6)
    np.testing.assert_allclose(obs["environment_state"][6:], env.goal_pos, rtol=1e-6)
    assert info["is_success"] is False and env.task_description
    assert abs(env.goal_pos[2] - env.block_pos[2]) < 1e-6  # on the table, never in the air
    assert np.linalg.norm(env.goal_pos[:2] - env.block_pos[:2]) >= MIN_CARRY


def test_actions_are_metres_clipped_at_the_peers_scale():
    env = FetchPickPlaceEnv()
    env.reset(seed=1)
    start = env.grip_pos.copy()
    for _ in range(5):
        _, _, _, _, info = env.step(np.array([0.01, 0.0, 0.0, 1.0], np.float32))
    assert not info["action_clipped"]
    # 5 steps of 1 cm: the peer re-anchors its mocap target at the gripper every step, and the gripper covers
    # about two thirds of each delta within the step
    assert 0.025 < env.grip_pos[0] - start[0] < 0.05
    assert np.abs(env.grip_pos[1:] - start[1:]).max() < 0.005
    _, _, _, _, info = env.step(np.array([0.2, 0.0, 0.0, 1.0], np.float32))
    assert info["action_clipped"] and env.action_space.high[0] == pytest.approx(MAX_DELTA)


def test_an_episode_runs_past_the_peers_own_50_step_limit_for_retries():
    """The peer truncates at 50 steps; a BGR episode needs room for an attempt, a recovery and retries: our
    registered env is not truncated before 4 x 50 steps."""
    import gymnasium as gym
    import numpy as np

    from lerobot_bgr_envs import FETCH_ID

    env = gym.make(FETCH_ID)
    env.reset(seed=0)
    still = np.zeros(env.action_space.shape, np.float32)
    truncated_at = None
    for t in range(1, 4 * 50 + 1):
        _, _, terminated, truncated, _ = env.step(still)
        if terminated or truncated:
            truncated_at = t
            break
    env.close()
    assert truncated_at is None or truncated_at == 4 * 50, truncated_at


def test_hidden_wall_stops_the_straight_carry_not_the_arc():
    results = {}
    for task in ("train", "test"):
        env = FetchPickPlaceEnv(task)
        for route in FetchExpert.ROUTES:
            results[task, route] = []
            for seed in range(4):
                env.reset(seed=seed)
                results[task, route].append(rollout(env, FetchExpert(env, None, route)))
    assert all(ok and not touched for ok, touched in results["train", "straight"] + results["train", "arc"])
    assert all(ok and not touched for ok, touched in results["test", "arc"])
    assert all(touched for _, touched in results["test", "straight"])
    assert sum(ok for ok, _ in results["test", "straight"]) <= 1
    a, _ = FetchPickPlaceEnv("train").reset(seed=5)
    b, _ = FetchPickPlaceEnv("test").reset(seed=5)
    for k in a:  # nothing of the wall is observed
        np.testing.assert_array_equal(a[k], b[k])


def test_the_peers_adroit_notice_is_dropped():
    """gymnasium-robotics prints a notice about its Adroit envs' rewards on import (irrelevant to Fetch; once per
    collect worker); getting the peer's env class through our wrapper drops that line."""
    import subprocess
    import sys

    def stderr_of(code: str) -> str:
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        return res.stderr

    assert "AdroitHand" in stderr_of("import gymnasium_robotics")  # the peer prints it: the filter does the work
    assert "AdroitHand" not in stderr_of("from lerobot_bgr_envs.fetch import peer_env_class; peer_env_class()")
