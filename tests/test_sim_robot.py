"""``--robot.type=bgr_sim_franka`` and ``--teleop.type=bgr_scripted_expert``: our Franka scenes behind LeRobot's
Robot / Teleoperator APIs, driven in-process and through ``lerobot-record`` -> ``lerobot-train`` as subprocesses.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

CLI_ENV = os.environ | {"OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}


def _robot(**kw):
    from lerobot.robots.utils import make_robot_from_config

    import lerobot_policy_bgr  # noqa: F401  (registers the robot and teleoperator types, as LeRobot's CLIs do)
    from lerobot_bgr_envs.config_sim_franka import BGRSimFrankaConfig

    return make_robot_from_config(BGRSimFrankaConfig(**kw))


def test_features_are_proprio_and_cameras_never_the_object_pose():
    robot = _robot(task="bgr_caddy", image_size=32)
    assert list(robot.observation_features) == [
        *(f"{n}.pos" for n in ("ee_x", "ee_y", "ee_z", "ee_rx", "ee_ry", "ee_rz", "gripper_width")),
        "agentview",
        "eye_in_hand",
    ]
    assert robot.observation_features["agentview"] == (32, 32, 3)
    assert list(robot.action_features) == [f"{n}.pos" for n in ("x", "y", "z", "rx", "ry", "rz", "gripper")]
    joint = _robot(task="bgr_objectlift", control="joint", image_size=0)
    assert joint.cameras == {} and len(joint.observation_features) == 8
    assert [k for k in joint.observation_features if k not in joint.action_features] == ["gripper_width.pos"]


@pytest.mark.parametrize(
    "kw,message",
    [
        ({"task": "bgr_point"}, "--robot.task='bgr_point'"),
        ({"control": "delta"}, "--robot.control='delta'"),
        ({"image_size": 8}, "--robot.image_size=8"),
        ({"episode_time_s": 0}, "--robot.episode_time_s=0"),
    ],
)
def test_bad_robot_config_is_refused_naming_the_flag(kw, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[")):
        _robot(**kw)


def test_return_to_initial_position_resets_the_scene_and_actions_step_it():
    """LeRobot's ``_return_to_initial_position`` sends the observation's ``.pos`` keys: the first one resets the
    scene (the next seed), the rest of the interpolation does nothing; a normal action steps the scene."""
    from lerobot_bgr_envs.scripted_expert import BGRScriptedExpert, BGRScriptedExpertConfig

    robot = _robot(task="bgr_objectlift", image_size=0, seed=5)
    expert = BGRScriptedExpert(BGRScriptedExpertConfig())
    expert.connect()
    robot.connect()
    try:
        start = robot.get_observation()
        for _ in range(20):
            robot.send_action(expert.get_action())
        moved = robot.get_observation()
        assert robot.scene == 0 and robot.step_in_scene == 20
        assert abs(moved["ee_z.pos"] - start["ee_z.pos"]) + abs(moved["ee_x.pos"] - start["ee_x.pos"]) > 0.01
        with pytest.raises(ValueError, match=r"missing \['gripper.pos'\]"):
            robot.send_action({k: 0.0 for k in robot.action_features if k != "gripper.pos"})
        initial = {k: v for k, v in start.items() if k.endswith(".pos")}
        for _ in range(3):
            robot.send_action(initial)
        assert robot.scene == 1 and robot.step_in_scene == 0 and not robot.success
        again = robot.get_observation()
        xyz = ("ee_x.pos", "ee_y.pos", "ee_z.pos")
        # back at a start pose (the next seed's joint noise moves it by a few cm at most)
        assert np.linalg.norm([again[k] - start[k] for k in xyz]) < 0.05
    finally:
        robot.disconnect()
        expert.disconnect()


def test_the_recorder_clock_never_resets_inside_an_episode(monkeypatch):
    """Signal 2: the scene resets on the first call once episode_time_s has passed, the arm is parked (actions
    held) until reset_time_s has passed since, and the next call starts the next episode's clock."""
    import lerobot_bgr_envs.sim_franka as sim

    now = [100.0]
    monkeypatch.setattr(sim.time, "perf_counter", lambda: now[0])
    robot = _robot(task="bgr_caddy", image_size=0, episode_time_s=1.0, reset_time_s=0.5)
    robot.connect()
    try:
        hold = {k: v for k, v in zip(robot.action_features, robot.env.eef_state(), strict=True)}
        phases = []
        for _ in range(40):  # 1/16 s per control step (exact in binary: no rounding at the phase edges)
            robot.get_observation()
            robot.send_action(hold)
            phases.append((robot.scene, robot.parked, robot.step_in_scene))
            now[0] += 1 / 16
        # 16 episode steps (t = 0 .. 15/16) that step scene 0, 8 parked (the reset phase) that step nothing,
        # then the next scene's episode
        assert phases[:16] == [(0, False, i + 1) for i in range(16)]
        assert phases[16:24] == [(1, True, 0)] * 8
        assert phases[24:] == [(1, False, i + 1) for i in range(16)]
    finally:
        robot.disconnect()


@pytest.mark.slow
def test_lerobot_record_with_the_scripted_expert_then_lerobot_train(tmp_path):
    from lerobot.datasets import LeRobotDataset

    root, events, repo = tmp_path / "demos", tmp_path / "events.jsonl", "bgr-tests/sim_objectlift"
    episode_s, reset_s = 15, 2  # the expert lifts within ~100 steps at 20 Hz; slower machines record fewer
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_record", "--robot.type=bgr_sim_franka",
           "--robot.task=bgr_objectlift", "--robot.image_size=48", f"--robot.episode_time_s={episode_s}",
           f"--robot.reset_time_s={reset_s}", f"--robot.events_path={events}", "--teleop.type=bgr_scripted_expert",
           f"--dataset.repo_id={repo}", f"--dataset.root={root}", "--dataset.num_episodes=2", "--dataset.fps=20",
           f"--dataset.episode_time_s={episode_s}", f"--dataset.reset_time_s={reset_s}",
           "--dataset.single_task=lift the object", "--dataset.push_to_hub=false", "--display_data=false",
           "--play_sounds=false"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-4000:]

    ds = LeRobotDataset(repo, root=root)
    assert ds.meta.total_episodes == 2 and ds.meta.fps == 20
    assert ds.meta.features["observation.state"]["names"] == [
        "ee_x.pos", "ee_y.pos", "ee_z.pos", "ee_rx.pos", "ee_ry.pos", "ee_rz.pos", "gripper_width.pos"]  # fmt: skip
    assert set(ds.meta.video_keys) == {"observation.images.agentview", "observation.images.eye_in_hand"}
    lengths = [int(n) for n in ds.meta.episodes["length"]]

    log = [json.loads(line) for line in events.read_text().splitlines()]
    resets = [e for e in log if e.get("reset")]
    assert [e["scene"] for e in resets] == [0, 1] and [e["seed"] for e in resets] == [0, 1]
    for scene, n_frames in enumerate(lengths):
        steps = [e for e in log if e.get("scene") == scene and "step" in e]
        # every recorded frame of episode i stepped scene i: the robot's clock can only be late, so at most the
        # first frame is the parked hold of a late un-park, and at most the first (unrecorded) step of the reset
        # phase reached the old scene before its reset
        assert n_frames - 1 <= len(steps) <= n_frames + 1, (scene, n_frames, len(steps))
    # the recorded actions are the expert's absolute targets: the arm descends and the gripper closes
    first = ds.hf_dataset.filter(lambda f: f["episode_index"] == 0)
    actions = np.stack([np.asarray(a) for a in first["action"]])
    assert actions[:, 2].min() < actions[0, 2] - 0.05 and actions[:, 6].max() > 0.5

    out = tmp_path / "train"
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_train", "--policy.type=diffusion",
           f"--dataset.repo_id={repo}", f"--dataset.root={root}", "--policy.device=cpu", "--policy.push_to_hub=false",
           "--steps=2",
           "--batch_size=4", "--num_workers=0", "--save_freq=2", "--wandb.enable=false",
           "--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true", "--policy.crop_shape=[40,40]",
           "--policy.down_dims=[32,64,128]", f"--output_dir={out}"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-4000:]
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").exists()


@pytest.mark.parametrize("flag,message", [("--robot.task=nonexistent", "--robot.task='nonexistent': expected one of"),
                                          ("--robot.image_size=-1", "--robot.image_size=-1: use 0")])  # fmt: skip
def test_a_bad_robot_flag_reaches_lerobots_cli_with_its_own_message(tmp_path, flag, message):
    """Through lerobot-record, as a user types it: the flag's own message, not draccus's "Couldn't instantiate"."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_record", "--robot.type=bgr_sim_franka", flag,
           "--teleop.type=bgr_scripted_expert", "--dataset.repo_id=local/x", f"--dataset.root={tmp_path / 'x'}",
           "--dataset.num_episodes=1", "--dataset.single_task=x", "--dataset.push_to_hub=false"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode != 0 and message in res.stderr, res.stderr[-2000:]
    assert "Couldn't instantiate" not in res.stderr and not (tmp_path / "x").exists()
