"""The plugin's ``EnvConfig`` types as ``lerobot-eval`` builds them (``create_envs``)."""

from pathlib import Path

import numpy as np
import pytest
from lerobot.envs.utils import NEW_ROLLOUT_OPTION

from lerobot_bgr_envs.configs import BGRPointEnv
from lerobot_bgr_envs.point import PointGoalsEnv


@pytest.fixture
def counted_steps(monkeypatch):
    """Physics steps per PointGoals env, counted where the simulation happens."""
    counts: dict[int, int] = {}
    step = PointGoalsEnv.step

    def counting(self, action):
        counts[id(self)] = counts.get(id(self), 0) + 1
        return step(self, action)

    monkeypatch.setattr(PointGoalsEnv, "step", counting)
    return counts


def test_a_finished_sub_env_stops_simulating_until_lerobot_evals_next_rollout(counted_steps):
    """lerobot-eval steps a batch until its last episode ends: a sub-env that reached its goal replays its
    terminal step (no physics, no autoreset into a discarded episode) until the next rollout's reset thaws it."""
    vec = BGRPointEnv(task="train").create_envs(n_envs=2)["bgr_point"][0]
    assert vec.call("_max_episode_steps") == (BGRPointEnv().episode_length,) * 2  # what the rollout reads
    inner = [e.unwrapped for e in vec.envs]
    vec.reset(seed=[0, 1], options={NEW_ROLLOUT_OPTION: True})
    goal = inner[0].goals[np.flatnonzero(~inner[0].blocked)[0]].copy()
    stay = inner[1].pos.copy()  # env 1 commands its own position: it never finishes
    for _ in range(200):
        obs, _, terminated, _, _ = vec.step(np.stack([goal, stay]).astype(np.float32))
        if terminated[0]:
            break
    assert terminated[0] and not terminated[1], "the point robot reached a free goal"
    done_at = counted_steps[id(inner[0])]
    terminal = obs["agent_pos"][0].copy()
    for _ in range(5):
        obs, reward, terminated, _, _ = vec.step(np.stack([goal, stay]).astype(np.float32))
        assert terminated[0] and reward[0] == 0.0 and np.array_equal(obs["agent_pos"][0], terminal)
    assert counted_steps[id(inner[0])] == done_at  # frozen: not simulated
    assert counted_steps[id(inner[1])] == done_at + 5  # the unfinished one goes on
    vec.reset(seed=[2, 3], options={NEW_ROLLOUT_OPTION: True})  # lerobot-eval's next rollout
    vec.step(np.stack([goal, stay]).astype(np.float32))
    assert counted_steps[id(inner[0])] == done_at + 1


def test_freeze_finished_false_is_lerobots_default_vector_env():
    vec = BGRPointEnv(task="train", freeze_finished=False).create_envs(n_envs=2)["bgr_point"][0]
    assert "FreezeAfterEpisodeEnd" not in str(vec.envs[0])
    assert "FreezeAfterEpisodeEnd" in str(BGRPointEnv(task="train").create_envs(n_envs=1)["bgr_point"][0].envs[0])


def test_eval_time_settings_are_lerobot_eval_flags_and_bad_names_are_refused():
    from lerobot_bgr_tools.studies.eval_time import eval_command, setting_flags

    assert setting_flags("batch8_unfrozen", 8) == [
        "--eval.batch_size=8", "--eval.use_async_envs=false", "--env.freeze_finished=false",
    ]  # fmt: skip
    cmd = eval_command("ckpt", "bgr_caddy", "test", 8, 1000, Path("o"), "batch8", [])
    assert cmd[:3] == ["lerobot-eval", "--policy.path=ckpt", "--env.type=bgr_caddy"] and "--output_dir=o" in cmd
    with pytest.raises(ValueError, match="expected batch<B>"):
        setting_flags("fast", 8)
    with pytest.raises(ValueError, match="between 1 and --episodes 8"):
        setting_flags("batch16", 8)
