"""CaddyGrasp and SimObjectLift: spaces, determinism, matched pairs, the invisible barrier, bad input."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from lerobot_bgr_envs import CADDY_ID, OBJECTLIFT_ID
from lerobot_bgr_envs.caddy import AFFORDANCE_NAMES, DEFAULT_BLOCKED, CaddyGraspEnv
from lerobot_bgr_envs.experts import CaddyExpert, ObjectLiftExpert
from lerobot_bgr_envs.franka_env import HOME_POSITION, HOME_ROTATION, tool_to_world_rotvec, topdown_rotvec
from lerobot_bgr_envs.objectlift import SimObjectLiftEnv
from lerobot_bgr_envs.objects import SPLIT_SIZES, catalogue, select_adversarial


def rollout(env, expert, steps: int = 250) -> tuple[bool, int]:
    for t in range(steps):
        _, _, terminated, _, info = env.step(expert.act())
        if terminated:
            return bool(info["is_success"]), t + 1
    return False, steps


@pytest.fixture(scope="module")
def caddy_test():
    env = CaddyGraspEnv("test", obs_type="pixels_state", image_size=64)
    yield env
    env.close()


# every gymnasium warning fails the checker test but two pieces of advice that do not fit a robot: normalised Box
# actions (ours are absolute end-effector targets in metres and the gripper command, rescaled by the base's
# normaliser) and finite observation bounds (positions and velocities are unbounded, as in gymnasium's own MuJoCo
# envs, which draw the same warning)
@pytest.mark.filterwarnings("ignore:.*we recommend using a symmetric and normalized space:UserWarning")
@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value is (-)?infinity:UserWarning")
@pytest.mark.filterwarnings("error::UserWarning")
@pytest.mark.parametrize("gym_id", [CADDY_ID, OBJECTLIFT_ID])
def test_gymnasium_env_checker(gym_id):
    env = gym.make(gym_id, task="train").unwrapped  # made through the registry: a spec, so render modes are checked
    check_env(env, skip_render_check=False)
    env.close()


def test_every_table_gives_a_task_the_same_horizon():
    """The paper's horizons (CaddyGrasp 600, SimObjectLift 400) agree in the gym registry, the LeRobot EnvConfig
    (what lerobot-eval truncates at) and the benchmark's task table."""
    from lerobot_bgr_tools.benchmark_presets import TASKS
    from lerobot_bgr_tools.factory import env_config

    assert gym.spec(CADDY_ID).max_episode_steps == 600 and gym.spec(OBJECTLIFT_ID).max_episode_steps == 400
    for env_type, cfg_id in (("bgr_caddy", CADDY_ID), ("bgr_objectlift", OBJECTLIFT_ID)):
        cfg = env_config(env_type, "train")
        assert cfg.gym_id == cfg_id
        assert cfg.gym_kwargs["max_episode_steps"] == gym.spec(cfg_id).max_episode_steps == TASKS[env_type].horizon


def test_determinism_under_a_seed():
    env = SimObjectLiftEnv("train")
    traces = []
    for _ in range(2):
        obs, info = env.reset(seed=5)
        expert = ObjectLiftExpert(env, np.random.default_rng(5))
        trace = [np.concatenate([obs["agent_pos"], obs["environment_state"]])]
        for _ in range(40):
            obs, *_ = env.step(expert.act())
            trace.append(np.concatenate([obs["agent_pos"], obs["environment_state"]]))
        traces.append((info["object_id"], np.stack(trace)))
    assert traces[0][0] == traces[1][0]
    np.testing.assert_array_equal(traces[0][1], traces[1][1])
    env.close()


def test_seedless_resets_continue_the_seeded_stream():
    """A vector env's autoreset calls reset() without a seed; the episodes that follow must still be decided by the
    first seed (objects included), or one autoreset episode changes a batched rollout's later random draws."""
    runs = []
    for _ in range(2):
        env = SimObjectLiftEnv("test")
        env.reset(seed=11)
        runs.append(
            [
                (info["object_id"], obs["environment_state"][:2].tolist())
                for obs, info in (env.reset() for _ in range(6))
            ]
        )
        env.close()
    assert runs[0] == runs[1]
    assert len({oid for oid, _ in runs[0]}) > 1  # the objects still vary from episode to episode


def test_caddy_matched_pair_starts_identically_pixel_for_pixel(caddy_test):
    train = CaddyGraspEnv("train", obs_type="pixels_state", image_size=64)
    for seed in (0, 3):
        a, _ = train.reset(seed=seed)
        b, info = caddy_test.reset(seed=seed)
        assert info["blocked"] == list(DEFAULT_BLOCKED)
        np.testing.assert_array_equal(a["agent_pos"], b["agent_pos"])
        np.testing.assert_array_equal(a["environment_state"], b["environment_state"])
        for cam in ("agentview", "eye_in_hand"):
            assert a["pixels"][cam].shape == (64, 64, 3) and a["pixels"][cam].dtype == np.uint8
            np.testing.assert_array_equal(a["pixels"][cam], b["pixels"][cam])
    train.close()


def test_barrier_is_invisible_and_unobserved(caddy_test):
    """Same scene, barriers placed vs parked: every camera pixel and every observation value is equal."""
    obs_blocked, _ = caddy_test.reset(seed=1, options={"blocked": ["center_handle", "right_rim"]})
    rs = caddy_test._rs
    mocap = rs.sim.model.body_mocapid[rs.sim.model.body_name2id("barrier_center_handle")]
    assert rs.sim.data.mocap_pos[mocap][2] > rs.table_top  # really placed, above the caddy
    render_blocked = caddy_test.render()
    obs_free, _ = caddy_test.reset(seed=1, options={"blocked": []})
    render_free = caddy_test.render()
    for cam in obs_free["pixels"]:
        assert obs_free["pixels"][cam].std() > 5  # a real picture
        np.testing.assert_array_equal(obs_blocked["pixels"][cam], obs_free["pixels"][cam])
    np.testing.assert_array_equal(obs_blocked["environment_state"], obs_free["environment_state"])
    assert render_free.std() > 5  # the human-view render (lerobot-eval's videos) shows no barrier either
    np.testing.assert_array_equal(render_blocked, render_free)


@pytest.mark.parametrize("affordance", ["center_handle", "left_end_handle", "right_rim"])
def test_barrier_blocks_its_affordance_and_only_it(affordance):
    env = CaddyGraspEnv("test", blocked=(affordance,))
    env.reset(seed=2)
    blocked_ok, _ = rollout(env, CaddyExpert(env, np.random.default_rng(0), affordance=affordance))
    assert not blocked_ok
    free = next(a for a in AFFORDANCE_NAMES if a != affordance)
    env.reset(seed=2)
    free_ok, steps = rollout(env, CaddyExpert(env, np.random.default_rng(0), affordance=free))
    assert free_ok and steps < 200
    # the caddy itself was never pushed by the barrier on the failed try: a stuck grasp leaves it on the table
    env.reset(seed=2)
    caddy0 = env._environment_state().copy()
    stuck = CaddyExpert(env, np.random.default_rng(0), affordance=affordance)
    for _ in range(150):
        *_, info = env.step(stuck.act())
    np.testing.assert_allclose(env._environment_state()[:3], caddy0[:3], atol=0.01)
    env.close()


def test_failure_flag_marks_barrier_contact():
    env = CaddyGraspEnv("test")
    env.reset(seed=0)
    expert = CaddyExpert(env, np.random.default_rng(0), affordance="center_handle")
    flags = []
    for _ in range(150):
        *_, info = env.step(expert.act())
        flags.append(info["failure"])
    assert any(flags) and not flags[0]
    env.close()


def test_recovery_home_is_the_demos_start_pose_and_reachable():
    """The retract must put the policy back in distribution: home = where every episode (and so every demo) starts."""
    env = CaddyGraspEnv("train")
    starts = np.array([env.reset(seed=s)[0]["agent_pos"][:6] for s in range(10)])
    np.testing.assert_allclose(starts[:, :3].mean(0), HOME_POSITION, atol=0.01)
    np.testing.assert_allclose(starts[:, 3:].mean(0), HOME_ROTATION, atol=0.03)
    action = np.concatenate([HOME_POSITION, HOME_ROTATION, [-1.0]]).astype(np.float32)
    env.reset(seed=0)
    for _ in range(60):
        obs, *_ = env.step(action)
    np.testing.assert_allclose(obs["agent_pos"][:3], HOME_POSITION, atol=0.01)
    np.testing.assert_allclose(obs["agent_pos"][3:6], HOME_ROTATION, atol=0.02)
    env.close()


def test_rotation_convention():
    from scipy.spatial.transform import Rotation

    for angle in np.linspace(-np.pi, np.pi, 9):
        r = topdown_rotvec(angle)
        assert abs(r[2]) <= np.pi / 2 + 1e-9  # never near the axis-angle discontinuity
        mat = Rotation.from_rotvec(tool_to_world_rotvec(r)).as_matrix()
        np.testing.assert_allclose(mat[:, 2], [0, 0, -1], atol=1e-9)  # tool z down
        closing = mat[:2, 0]
        assert abs(abs(closing @ [np.cos(angle), np.sin(angle)]) - 1) < 1e-9  # fingers close along `angle`


def test_object_catalogue_is_fixed_and_disjoint():
    splits = {s: catalogue(s) for s in ("train", "test", "adversarial")}
    assert {s: len(c) for s, c in splits.items()} == SPLIT_SIZES
    assert catalogue("train") == splits["train"]  # deterministic
    ids = [o.id for c in splits.values() for o in c]
    assert len(ids) == len(set(ids))
    assert len({o.kind for o in splits["train"]}) >= 6
    assert all(o.priority == 1 and o.friction < 0.3 for o in splits["adversarial"])
    train_dims = {o.dims for o in splits["train"]}
    assert not any(o.dims in train_dims for o in splits["test"] if o.dims)  # held out, not copies
    picked = select_adversarial(splits["test"], lambda o: len(o.id) % 3 / 2, n=3)
    assert [s for _, s in picked] == sorted(len(o.id) % 3 / 2 for o in splits["test"])[:3]


def test_objectlift_variants_share_start_state_and_apply_friction():
    train, adv = SimObjectLiftEnv("train"), SimObjectLiftEnv("adversarial")
    a, ia = train.reset(seed=4)
    b, ib = adv.reset(seed=4)
    assert ia["object_id"].startswith("tra") and ib["object_id"].startswith("adv")
    np.testing.assert_array_equal(a["agent_pos"], b["agent_pos"])
    np.testing.assert_allclose(a["environment_state"][:2], b["environment_state"][:2])  # same placement
    gids = adv._rs.object_geom_ids()
    assert np.allclose(adv._rs.sim.model.geom_friction[gids, 0], adv.object_spec.friction)
    assert (adv._rs.sim.model.geom_priority[gids] == 1).all()
    _, info = adv.reset(seed=0, options={"object_id": "tes003_" + catalogue("test")[3].kind})
    assert info["object_id"] == catalogue("test")[3].id
    train.close()
    adv.close()


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="unknown task variant 'hard'"):
        CaddyGraspEnv("hard")
    with pytest.raises(ValueError, match="unknown caddy affordance"):
        CaddyGraspEnv("test", blocked=("lid",))
    with pytest.raises(ValueError, match="image_size 20 is not supported"):
        SimObjectLiftEnv("train", obs_type="pixels", image_size=20)
    with pytest.raises(ValueError, match="unknown task variant"):
        SimObjectLiftEnv("novel")
    env = SimObjectLiftEnv("test")
    with pytest.raises(ValueError, match="unknown SimObjectLift object id 'banana'"):
        env.reset(seed=0, options={"object_id": "banana"})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(7, np.nan))
    far = np.array([5.0, 0, 1.0, 0, 0, 0, -1], np.float32)
    *_, info = env.step(far)
    assert info["action_clipped"]
    env.close()


def test_env_configs_map_features_for_lerobot():
    from lerobot.envs.configs import EnvConfig
    from lerobot.envs.utils import env_to_policy_features

    import lerobot_policy_bgr  # noqa: F401  (the plugin import LeRobot does at start-up registers the types)

    caddy = EnvConfig.get_choice_class("bgr_caddy")(task="test", obs_type="pixels_state", image_size=64)
    feats = env_to_policy_features(caddy)
    assert set(feats) == {
        "action",
        "observation.state",
        "observation.environment_state",
        "observation.images.agentview",
        "observation.images.eye_in_hand",
    }
    assert feats["observation.images.agentview"].shape == (3, 64, 64) and feats["action"].shape == (7,)
    lift = EnvConfig.get_choice_class("bgr_objectlift")(task="adversarial")
    assert lift.gym_kwargs["max_episode_steps"] == 400 and lift.fps == 20
    with pytest.raises(ValueError, match="unknown bgr_objectlift task"):
        EnvConfig.get_choice_class("bgr_objectlift")(task="hard")
    with pytest.raises(ValueError, match="unknown caddy affordance"):
        EnvConfig.get_choice_class("bgr_caddy")(task="test", blocked=["lid"])


@pytest.mark.slow
@pytest.mark.full  # 3 min each; in CI every collect run needs the experts to succeed (slow demos are rejected)
@pytest.mark.parametrize("cls,expert", [(CaddyGraspEnv, CaddyExpert), (SimObjectLiftEnv, ObjectLiftExpert)])
def test_expert_success_on_train_variants(cls, expert):
    env = cls("train")
    results = []
    for seed in range(20):
        env.reset(seed=seed)
        results.append(rollout(env, expert(env, np.random.default_rng(seed))))
    rate = np.mean([ok for ok, _ in results])
    assert rate >= 0.9, results
    env.close()


def test_objectlift_objects_override_replaces_the_split():
    from lerobot_bgr_envs.configs import BGRObjectLiftEnv
    from lerobot_bgr_envs.objects import candidate_pool, lookup

    picked = [o.id for o in candidate_pool(4)[2:4]]
    assert [lookup(i) for i in picked] == list(candidate_pool(4)[2:4])  # a pool id names the same draw at any size
    env = SimObjectLiftEnv("adversarial", objects=tuple(picked))
    seen = {env.reset(seed=s)[1]["object_id"] for s in range(12)}
    env.close()
    assert seen == set(picked)
    assert BGRObjectLiftEnv(task="adversarial", objects=picked).gym_kwargs["objects"] == tuple(picked)
    with pytest.raises(ValueError, match="unknown SimObjectLift object id 'pool999_box'"):
        BGRObjectLiftEnv(task="adversarial", objects=["pool999_box"])
    with pytest.raises(ValueError, match="objects is empty"):
        SimObjectLiftEnv("test", objects=())


def test_local_regrasp_releases_the_object_and_waits_over_it():
    """`recovery.local_retries`: triggered with the object in a closed gripper, the local re-grasp opens, rises
    5 cm over the grasp through the OSC controller's lag, and leaves the object on the table under it."""
    import torch

    from lerobot_bgr.action_space import ActionSpace
    from lerobot_bgr.closed_loop import ClosedLoopRecovery

    env = SimObjectLiftEnv("train")
    obs, _ = env.reset(seed=3)
    on_table = env.object_frame()[0][2]
    expert = ObjectLiftExpert(env, np.random.default_rng(3))
    for _ in range(200):
        action = expert.act()
        obs, *_ = env.step(action)
        if expert.script.phase == "lift":
            break
    assert expert.script.phase == "lift"
    space = ActionSpace("absolute_ee", action_dim=7, state_dim=obs["agent_pos"].shape[0], position=(0, 1, 2),
                        state_position=(0, 1, 2), rotation=(3, 6), state_rotation=(3, 6), gripper=6,
                        gripper_open=-1.0, lift_axis=2)  # fmt: skip
    rec = ClosedLoopRecovery(1, space, home_position=HOME_POSITION, local_retries=1, max_steps=100)
    grasp = obs["agent_pos"][:3].copy()
    rec.start([0], torch.as_tensor(obs["agent_pos"]).unsqueeze(0), torch.as_tensor(action).unsqueeze(0))
    for _ in range(100):
        if not rec.active[0]:
            break
        obs, *_ = env.step(rec.next_action([0], torch.as_tensor(obs["agent_pos"]).unsqueeze(0))[0].numpy())
    assert rec.outcomes[0] == "local"
    np.testing.assert_allclose(obs["agent_pos"][:3], grasp + [0, 0, 0.05], atol=0.015)
    for _ in range(10):  # the released object stays down
        obs, _, _, _, info = env.step(np.r_[obs["agent_pos"][:6], -1.0].astype(np.float32))
    assert abs(env.object_frame()[0][2] - on_table) < 0.01 and not info["is_success"]
    env.close()


def test_state_only_envs_make_their_gl_context_on_first_render():
    """robosuite gives every env an offscreen GL context (~0.45 GB each in software EGL); a state-only env makes
    one only when render() is first called, its frame equal to a camera env's, and a reset keeps it."""
    state, pixels = CaddyGraspEnv("test", image_size=64), CaddyGraspEnv("test", obs_type="pixels_state", image_size=64)
    state.reset(seed=5)
    pixels.reset(seed=5)
    assert state._rs.sim._render_context_offscreen is None
    frame = state.render()
    np.testing.assert_array_equal(frame, pixels.render())
    state.reset(seed=5)
    assert state._rs.sim._render_context_offscreen is not None
    np.testing.assert_array_equal(state.render(), frame)
    state.close()
    pixels.close()


def test_the_arena_is_sized_for_the_task_not_robosuites_default():
    """64 MB of MuJoCo arena instead of robosuite's njmax/nconmax = 5000 (1.3 GB); an expert grasp fits easily."""
    env = CaddyGraspEnv("train")
    env.reset(seed=0)
    expert = CaddyExpert(env, np.random.default_rng(0))
    ok, _ = rollout(env, expert)
    model, data = env._rs.sim.model._model, env._rs.sim.data._data
    assert ok and model.narena == 64 * 2**20 and data.maxuse_arena < model.narena / 100
    env.close()


def test_expert_success_needs_a_start_state():
    """``select-adversarial --expert-episodes 0`` makes no expert tries (the caller skips them); asked for none
    directly, the rate is undefined and refused rather than divided by zero."""
    from lerobot_bgr_tools.select_adversarial import expert_success

    with pytest.raises(ValueError, match="at least one start state"):
        expert_success("pool002_box", [])
