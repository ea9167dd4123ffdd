"""The bgr policy: batched sampling, per-env independence, checkpoints, bad input, the real CLIs, learning."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.envs.utils import preprocess_observation
from point_policies import (
    POINT_GEOMETRY_FLAGS,
    REPO,
    make_bgr,
    make_checkpoint,
    point_value_config,
    record_point_demos,
    tiny_diffusion_config,
)

from lerobot_bgr_envs.point import PointGoalsEnv
from lerobot_bgr_tools.evaluate import evaluate
from lerobot_policy_bgr.bgr.modeling_bgr import BGRPolicy

CLI_ENV = os.environ | {"OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("point") / "demos"
    record_point_demos(root, episodes=30)
    return root


@pytest.fixture(scope="module")
def ckpts(demos, tmp_path_factory):
    """Untrained (random-weight) sub-policies in lerobot-train's checkpoint layout: plumbing tests only."""
    out = tmp_path_factory.mktemp("ckpt")
    base = make_checkpoint(tiny_diffusion_config(), demos, out / "base")
    value = make_checkpoint(point_value_config(), demos, out / "value")
    return base, value


def obs_batch(envs_pos):
    """A preprocessed observation batch for point robots at the given positions."""
    env = PointGoalsEnv()
    n = len(envs_pos)
    raw = {
        "agent_pos": np.asarray(envs_pos, np.float32),
        "environment_state": np.repeat(env.goals.flatten()[None], n, 0),
    }
    batch = preprocess_observation(raw)
    batch["task"] = ["reach"] * n
    return batch


def test_batched_sampling_gives_distinct_chunks_equal_to_per_env_calls(ckpts):
    policy, pre, _ = make_bgr(*ckpts)
    policy.select_action(pre(obs_batch([[0.0, 0.0], [0.3, 0.1], [-0.2, 0.4]])))
    horizon, adim = policy.base.config.horizon, 2
    counts = torch.tensor([4, 4, 4])
    noise = torch.randn(12, horizon, adim, generator=torch.Generator().manual_seed(0))
    batched = policy.sample_chunks(torch.arange(3), counts, noise=noise)
    assert batched.shape == (12, policy.base.config.n_action_steps, adim)
    for e in range(3):
        rows = batched[4 * e : 4 * e + 4]
        assert torch.cdist(rows.flatten(1), rows.flatten(1)).triu(1)[torch.triu(torch.ones(4, 4), 1) > 0].min() > 0
        single = policy.sample_chunks(torch.tensor([e]), torch.tensor([4]), noise=noise[4 * e : 4 * e + 4])
        torch.testing.assert_close(single, rows, atol=1e-4, rtol=1e-4)


def test_one_env_recovering_does_not_disturb_another(ckpts):
    policy, pre, _ = make_bgr(*ckpts, mode="bgr", k=3)
    stalled = torch.zeros(50)
    stalled[10] = 1.0
    step = [0]

    def fake_values(batch):  # env 0 stalls, env 1 progresses at twice the expert rate
        p = torch.zeros(2, 50)
        p[0] = stalled
        p[1, min(49, 10 + 3 * step[0])] = 1.0
        return p

    policy._value_distribution = fake_values
    batch = obs_batch([[0.3, 0.0], [0.1, 0.1]])  # env 0 away from home: its recovery takes several steps
    for step[0] in range(3):
        policy.select_action(pre(batch))
    loop = policy.step_loop
    queue1, cursor1 = loop.queue[1].clone(), int(loop.cursor[1])
    step[0] = 3
    policy.select_action(pre(batch))  # env 0 has k steps of history now: it triggers
    ctrl = policy.controller
    assert ctrl.recovering.tolist() == [True, False] and ctrl.recoveries.tolist() == [1, 0]
    assert ctrl.memory.counts.tolist() == [1, 0]
    torch.testing.assert_close(loop.queue[1], queue1)  # env 1 keeps its chunk and position in it
    assert int(loop.cursor[1]) == cursor1 + 1
    assert bool(loop.fresh[0]) and not bool(loop.fresh[1])


def test_point_seedless_resets_continue_the_seeded_stream():
    """Autoresets (reset without a seed) draw the blocked goals from the env's stream, not from fresh entropy."""
    runs = []
    for _ in range(2):
        env = PointGoalsEnv(task="test")
        env.reset(seed=11)
        runs.append([(env.reset()[0]["agent_pos"].tolist(), env.blocked.tolist()) for _ in range(6)])
    assert runs[0] == runs[1]
    assert len({tuple(b) for _, b in runs[0]}) > 1


def test_record_values_traces_base_mode_rollouts_per_episode(ckpts):
    policy, pre, post = make_bgr(*ckpts, mode="base", record_values=True)
    assert not policy.make_controller(1).needs_values  # base mode alone would not run the value head
    traces = []
    outcomes = evaluate(
        policy, pre, post, lambda: PointGoalsEnv(task="test"), [0, 1, 2], horizon=12, batch_size=2, value_traces=traces
    )
    assert [len(t) for t in traces] == [o.steps for o in outcomes] == [12, 12, 12]
    assert all(t.shape[-1] == 50 and torch.allclose(t.sum(-1), torch.ones(len(t))) for t in traces)
    # the last batch (seed 2 alone) is still readable after the rollout; it is what the value head says there
    torch.testing.assert_close(policy.value_trace()[:, 0], traces[2])
    env = PointGoalsEnv(task="test")
    obs, _ = env.reset(seed=2)
    batch = preprocess_observation({k: v[None] for k, v in obs.items()})
    batch["task"] = ["reach"]
    torch.testing.assert_close(policy._value_distribution(pre(batch))[0], traces[2][0])
    with pytest.raises(ValueError, match="record_values"):
        make_bgr(*ckpts, mode="base")[0].value_trace()


class _EndsEarly(PointGoalsEnv):
    """Terminates after ``3 + seed`` steps; counts its steps and resets."""

    made: list = []

    def __init__(self):
        super().__init__(task="test")
        self.steps = self.resets = 0
        _EndsEarly.made.append(self)

    def reset(self, *, seed=None, options=None):
        self.resets += 1
        self.end = 3 + seed
        return super().reset(seed=seed, options=options)

    def step(self, action):
        self.steps += 1
        obs, reward, _, trunc, info = super().step(action)
        return obs, reward, self.steps >= self.end, trunc, info


def test_finished_episodes_are_neither_stepped_nor_reset(ckpts):
    """A batch runs until its longest episode ends; the others must not keep simulating (cost) or autoreset into
    new episodes (whose draws would reach the batch's shared sampling)."""
    policy, pre, post = make_bgr(*ckpts, mode="bgr_no_skew", expected_progress_per_step=0.01)
    _EndsEarly.made.clear()
    outcomes = evaluate(policy, pre, post, _EndsEarly, [0, 4, 1], horizon=50, batch_size=3)
    assert [o.steps for o in outcomes] == [3, 7, 4]
    assert [(e.steps, e.resets) for e in _EndsEarly.made] == [(3, 1), (7, 1), (4, 1)]


def test_calibrate_cli_writes_the_ratio_it_prints(ckpts, tmp_path, capsys):

    from lerobot_bgr_tools import calibrate

    out = tmp_path / "cal.json"
    record = calibrate.calibrate(str(ckpts[0]), str(ckpts[1]), "bgr_point", out, episodes=3, seed=5, horizon=10,
                                 batch_size=2)  # fmt: skip
    assert json.loads(out.read_text()) == json.loads(json.dumps(record))
    assert record["seeds"] == [5, 6, 7] and record["k"] == 8  # the point task's bgr look-back
    # random-weight policies never reach a goal in 10 steps: nothing to calibrate on, the paper's ratio stays
    assert record["base_success"] == 0 and record["progress_ratio"] == 1.0 and "no successful" in record["reason"]
    printed = capsys.readouterr()
    assert printed.out.startswith("progress_ratio 1.000 (no successful rollouts") and str(out) in printed.out
    # a refused calibration is not deployable: no "evaluate with" line, the refusal and what to try on stderr
    assert "evaluate with" not in printed.out and "CALIBRATION REFUSED: no successful" in printed.err


def test_calibrate_from_recorded_rollouts_reads_the_traces_a_live_run_records(ckpts, tmp_path):
    """``calibrate --rollouts``: the value head read over recorded frames gives the traces the live calibration
    records on the same start states, and the record's scores are those traces' (successes from outcomes.json)."""
    from lerobot_bgr.calibration import min_progress_ratio
    from lerobot_bgr.step_loop import attempt_signals
    from lerobot_bgr_tools import calibrate, rollouts
    from lerobot_bgr_tools.factory import make_bgr_policy, make_env_fn

    base, value = map(str, ckpts)
    folder = tmp_path / "rollouts"
    rollouts.record_rollouts(base, value, "bgr_point", folder, episodes=3, seed=5, horizon=10, batch_size=2)
    recorded, _ = rollouts.rollout_traces(value, rollouts.load_rollouts(folder)[0])
    policy, pre, post = make_bgr_policy("bgr_point", "train", base, value, "base", {"record_values": True})
    live, signals = [], []
    torch.manual_seed(0)  # as record_rollouts
    evaluate(policy, pre, post, make_env_fn("bgr_point", "train"), [5, 6, 7], horizon=10, batch_size=2,
             value_traces=live, attempt_traces=signals)  # fmt: skip
    assert [t.shape[0] for t in recorded] == [t.shape[0] for t in live] == [10, 10, 10]
    for a, b in zip(recorded, live, strict=True):
        torch.testing.assert_close(a, b.double(), atol=1e-5, rtol=1e-4)
    # the grasp and lag signals a judge rule reads: recomputed from the recorded frames as the loop had them live
    arrays = rollouts.episode_arrays(rollouts.load_rollouts(folder)[0])
    for (g, lag), (acts, states) in zip(signals, arrays, strict=True):
        g2, lag2 = attempt_signals(policy.action_space, acts, states)
        assert g.tolist() == g2.tolist() and len(lag) == 10 and float(lag.max()) > 0
        torch.testing.assert_close(lag, lag2, atol=1e-5, rtol=1e-4)
    # random weights never succeed: say they all did, so every trace sets the ratio
    outcomes = json.loads((folder / "outcomes.json").read_text())
    (folder / "outcomes.json").write_text(json.dumps(outcomes | {"success": [True] * 3}))
    record = calibrate.calibrate_from_rollouts(base, value, "bgr_point", folder, tmp_path / "cal.json", n_std=1.0)
    rate, k = record["expected_progress_per_step"], record["k"]
    expected = [min_progress_ratio(t.double(), k, 1.0, rate) for t in live]
    assert record["seeds"] == [5, 6, 7] and record["n_std"] == 1.0 and record["rollouts"] == str(folder)
    np.testing.assert_allclose(record["per_rollout_min_ratio"], expected, rtol=1e-4, atol=1e-6)
    assert json.loads((tmp_path / "cal.json").read_text()) == json.loads(json.dumps(record))
    # rollouts on another variant are refused, naming it
    (folder / "outcomes.json").write_text(json.dumps(outcomes | {"variant": "test"}))
    with pytest.raises(ValueError, match="bgr_point/test: calibrate on bgr_point/train"):
        calibrate.calibrate_from_rollouts(base, value, "bgr_point", folder, tmp_path / "cal2.json")


@pytest.mark.parametrize(
    "flags,match",
    [
        (["--judge", "before_grasp"], "--policy.judge=before_grasp needs a gripper dim"),
        (["--judge", "before_grasp_or_obstructed"], "needs --policy.action_space.obstruction_lag"),
    ],
)
def test_calibrating_for_a_judge_rule_the_robot_cannot_run_is_refused_before_any_rollout(ckpts, tmp_path, flags,
                                                                                        match):  # fmt: skip
    """``calibrate --judge``: the rule is checked as lerobot-eval checks it (the point task has no gripper)."""
    from lerobot_bgr_tools.cli import main

    argv = ["calibrate", "--base", str(ckpts[0]), "--value", str(ckpts[1]), "--env", "bgr_point",
            "--out", str(tmp_path / "c.json"), "--episodes", "2", *flags]  # fmt: skip
    with pytest.raises((ValueError, SystemExit), match=match):
        main(argv)
    assert not (tmp_path / "c.json").exists()


def test_checkpoint_is_self_contained_and_reloads(ckpts, tmp_path):
    policy, _, _ = make_bgr(
        *ckpts,
        mode="bgr_no_skew",
        num_samples=3,
        skew={"min_distance": 0.05, "first_chunks": 3},
        action_space={"grasp_threshold": 0.5},
    )
    policy.save_pretrained(tmp_path / "bgr")
    files = {p.relative_to(tmp_path / "bgr").as_posix() for p in (tmp_path / "bgr").rglob("*") if p.is_file()}
    for sub in ("base", "value"):
        assert {f"{sub}/config.json", f"{sub}/model.safetensors", f"{sub}/policy_preprocessor.json"} <= files
    assert {"config.json", "policy_preprocessor.json", "policy_postprocessor.json"} <= files
    assert all(f.endswith((".json", ".safetensors")) for f in files), files  # nothing to unpickle
    saved = json.loads((tmp_path / "bgr" / "config.json").read_text())
    assert saved["type"] == "bgr" and saved["base_policy_path"] is None and saved["mode"] == "bgr_no_skew"
    loaded = BGRPolicy.from_pretrained(tmp_path / "bgr")
    assert (
        loaded.config.num_samples == 3
        and loaded.config.skew.min_distance == 0.05
        and loaded.config.skew.first_chunks == 3
    )
    loop = loaded.make_step_loop(1)
    # nested choices reach the step loop
    assert (loop.skew.min_distance, loop.skew.first_chunks, loop.space.grasp_threshold) == (0.05, 3, 0.5)
    for (k, a), (_, b) in zip(policy.state_dict().items(), loaded.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, msg=k)


def test_bundle_two_checkpoints_into_one_bgr_checkpoint(ckpts, tmp_path):
    from lerobot_bgr_tools.cli import main

    base, value = ckpts
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"progress_ratio": 0.42, "k": 8, "n_std": 2.0}))
    out = tmp_path / "bundle"
    args = ["bundle", "--base", str(base), "--value", str(value), "--out", str(out), "--calibration", str(cal)]
    assert main([*args, "--set", "num_samples=3", "recovery.max_steps=40", 'mode="bgr_no_skew"']) == 0
    loaded = BGRPolicy.from_pretrained(out)
    c = loaded.config
    assert (c.progress_ratio, c.k, c.num_samples, c.mode, c.recovery.max_steps) == (0.42, 8, 3, "bgr_no_skew", 40)
    assert c.action_space.type == "absolute_ee" and loaded.action_space.position == (0, 1)
    assert {"observation.state", "observation.environment_state"} <= set(c.input_features)
    for (k, a), (_, b) in zip(make_bgr(base, value)[0].state_dict().items(), loaded.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, msg=k)
    with pytest.raises(SystemExit, match="exists and is not empty"):
        main(args)
    # a refused calibration (the paper's ratio kept, with the reason) is not shipped silently
    cal.write_text(json.dumps({"progress_ratio": 1.0, "k": 8, "n_std": 2.0, "reason": "conformal refused: ..."}))
    refused = ["bundle", "--base", str(base), "--value", str(value), "--calibration", str(cal)]
    with pytest.raises(SystemExit, match=r"was refused \(conformal refused: ...\).*--allow-refused-calibration"):
        main([*refused, "--out", str(tmp_path / "refused")])
    assert not (tmp_path / "refused").exists()
    assert main([*refused, "--out", str(tmp_path / "allowed"), "--allow-refused-calibration"]) == 0
    assert BGRPolicy.from_pretrained(tmp_path / "allowed").config.progress_ratio == 1.0


def test_bad_input_is_refused_when_the_policy_is_built(ckpts, tmp_path):
    base, value = ckpts
    with pytest.raises(ValueError, match=r"'bgr_value' policy; bgr needs one of \['diffusion', 'multi_task_dit'\]"):
        make_bgr(value, value)
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in ("config.json", "model.safetensors"):
        (broken / f).write_bytes((base / f).read_bytes())
    with pytest.raises(FileNotFoundError, match="missing.*policy_preprocessor.json"):
        make_bgr(broken, value)
    with pytest.raises(ValueError, match=r"position dims \(0, 5\) out of range for the 2-D actions"):
        make_bgr(base, value, action_space={"position_dims": (0, 5)})
    with pytest.raises(ValueError, match=r"position dims \(0, 1\) \(actions\) and state position dims \(0,\)"):
        make_bgr(base, value, action_space={"state_position_dims": (0,)})
    with pytest.raises(ValueError, match="home_position must have 2 values"):
        make_bgr(base, value, recovery={"home_position": (0.0, 0.0, 1.0)})
    with pytest.raises(ValueError, match="only supported for absolute_ee"):
        make_bgr(base, value, action_space={"type": "delta_ee", "rotation_dims": (0, 3)})
    # the point demos' actions are absolute targets: declared deltas, they would move a metre per step
    with pytest.raises(ValueError, match="more than a quarter of the .* range observed"):
        make_bgr(base, value, action_space={"type": "delta_ee"})
    with pytest.raises(ValueError, match="value head has 50 bins"):
        make_bgr(base, value, num_bins=20)
    from point_policies import point_env_features

    from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig

    inputs, outputs = point_env_features()
    inputs.pop("observation.environment_state")
    with pytest.raises(ValueError, match=r"expects inputs \['observation.environment_state'\]"):
        BGRPolicy(
            BGRConfig(
                device="cpu",
                base_policy_path=str(base),
                value_policy_path=str(value),
                input_features=inputs,
                output_features=outputs,
            )
        )


def test_huge_observation_gives_an_error_naming_the_sub_policy_not_nan_actions(ckpts):
    policy, pre, _ = make_bgr(*ckpts)
    with pytest.raises(ValueError, match=r"the base policy produced a non-finite action chunk for env \[1\]"):
        policy.select_action(pre(obs_batch([[0.0, 0.0], [1e30, 0.0]])))


BAD_FLAGS = {  # flag -> the message lerobot-eval must show (draccus used to hide them all behind one line)
    "--policy.mode=foo": "--policy.mode must be one of",
    "--policy.num_samples=0": "--policy.num_samples must be >= 1",
    "--policy.k=0": "--policy.k must be >= 1",
    "--policy.n_std=-1": "--policy.n_std must be a finite number >= 0",
    "--policy.progress_ratio=0": "--policy.progress_ratio must be a finite number > 0",
    "--policy.base_num_inference_steps=-3": "--policy.base_num_inference_steps must be >= 1",
    "--policy.expected_progress_per_step=0": "--policy.expected_progress_per_step must lie in",
    "--policy.action_space.type=velocity": "--policy.action_space.type must be one of",
    "--policy.recovery.max_steps=0": "--policy.recovery.max_steps must be >= 1",
    "--policy.recovery.local_retries=-1": "--policy.recovery.local_retries must be >= 0",
    "--policy.recovery.local_retries=1": "lifts along the action space's lift axis",  # the planar point robot
    "--policy.skew.points=path": "--policy.skew.points must be one of chunk, end, heading",
    "--policy.skew.heading_gain=-1": "--policy.skew.heading_gain must be >= 0",
    "--policy.skew.min_distance=0": "--policy.skew.min_distance must be > 0",
    "--policy.skew.first_chunks=0": "--policy.skew.first_chunks must be >= 1",
    "--policy.skew.avoid=never": "--policy.skew.avoid must be one of all, before_grasp, obstructed",
    "--policy.skew.avoid=obstructed": "--policy.skew.avoid=obstructed needs --policy.action_space.obstruction_lag",
    "--policy.action_space.obstruction_lag=-0.1": "--policy.action_space.obstruction_lag must be > 0",
    "--policy.judge=before_grasp_or_obstructed": "needs --policy.action_space.obstruction_lag",
    "--policy.skew.avoid=before_grasp": "needs a gripper dim",  # the point robot has none
    "--policy.action_space.grasp_threshold=0": "--policy.action_space.grasp_threshold must be > 0",
    "--policy.judge=sometimes": "--policy.judge must be one of always, before_grasp, before_grasp_or_obstructed",
    "--policy.judge=before_grasp": "--policy.judge=before_grasp needs a gripper dim",  # the point robot has none
    "--policy.base_policy_path=VALUE": "is a 'bgr_value' policy; bgr needs one of ['diffusion', 'multi_task_dit']",
    "--policy.value_policy_path=/nonexistent": "value checkpoint /nonexistent does not exist",
}


# one of each kind through the real CLIs (a top-level field, a nested part, a sub-checkpoint of the wrong type, a
# missing path): each subprocess costs ~20 s of imports; every message is checked in-process below
CLI_FLAGS = ["--policy.mode=foo", "--policy.action_space.type=velocity", "--policy.base_policy_path=VALUE",
             "--policy.value_policy_path=/nonexistent"]  # fmt: skip


@pytest.mark.parametrize("flag", sorted(BAD_FLAGS))
def test_each_config_error_is_raised_when_the_policy_is_built(ckpts, flag):
    base, value = ckpts
    key, raw = flag.removeprefix("--policy.").split("=", 1)
    paths = {"base_policy_path": base, "value_policy_path": value}
    if key in paths:
        paths[key] = value if raw == "VALUE" else raw
        overrides = {}
    else:
        try:
            parsed = json.loads(raw)
        except json.JSONDecodeError:
            parsed = raw
        part, _, field = key.rpartition(".")
        overrides = {part: {field: parsed}} if part else {key: parsed}
    mode = overrides.pop("mode", "bgr")
    with pytest.raises((ValueError, FileNotFoundError), match=re.escape(BAD_FLAGS[flag])):
        make_bgr(paths["base_policy_path"], paths["value_policy_path"], mode=mode, **overrides)


@pytest.mark.slow
@pytest.mark.parametrize("flag", CLI_FLAGS)
def test_lerobot_eval_shows_each_config_error(ckpts, tmp_path, flag):
    base, value = ckpts
    flag = flag.replace("VALUE", str(value))
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_eval", "--env.type=bgr_point", "--eval.n_episodes=1",
           "--eval.use_async_envs=false", "--policy.type=bgr", f"--policy.base_policy_path={base}",
           f"--policy.value_policy_path={value}", "--policy.device=cpu", flag,
           f"--output_dir={tmp_path / 'e'}"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=CLI_ENV)
    assert res.returncode != 0
    assert BAD_FLAGS[flag.replace(str(value), "VALUE")] in res.stderr, res.stderr[-2000:]
    assert "Couldn't instantiate class BGRConfig" not in res.stderr


@pytest.mark.slow
def test_lerobot_train_shows_a_config_error(demos, ckpts, tmp_path):
    flag = "--policy.action_space.type=velocity"
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_train", "--policy.type=bgr",
           f"--policy.base_policy_path={ckpts[0]}", f"--policy.value_policy_path={ckpts[1]}",
           f"--dataset.repo_id={REPO}", f"--dataset.root={demos}", "--policy.device=cpu",
           "--policy.push_to_hub=false", "--steps=1", "--num_workers=0", "--env_eval_freq=0",
           f"--output_dir={tmp_path / 't'}", flag]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=CLI_ENV)
    assert res.returncode != 0
    assert BAD_FLAGS[flag] in res.stderr, res.stderr[-2000:]


def test_nan_observation_names_env_and_key(ckpts):
    policy, pre, _ = make_bgr(*ckpts)
    batch = obs_batch([[0.0, 0.0], [float("nan"), 0.0]])
    with pytest.raises(ValueError, match=r"observation.state of env \[1\] is NaN"):
        policy.select_action(pre(batch))


def _eval(args, out):
    cmd = [
        sys.executable,
        "-m",
        "lerobot.scripts.lerobot_eval",
        "--env.type=bgr_point",
        "--env.task=test",
        "--eval.n_episodes=2",
        "--eval.batch_size=2",
        "--eval.use_async_envs=false",
        "--policy.device=cpu",
        f"--output_dir={out}",
        *args,
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-4000:]
    assert "from scratch" not in res.stdout + res.stderr  # the sub-policies are trained ones (both LeRobot lines)
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    return info


def test_lerobot_eval_with_type_and_with_saved_path(ckpts, tmp_path):
    base, value = ckpts
    _eval(
        [
            "--policy.type=bgr",
            f"--policy.base_policy_path={base}",
            f"--policy.value_policy_path={value}",
            *POINT_GEOMETRY_FLAGS,
        ],
        tmp_path / "by_type",
    )
    policy, _, _ = make_bgr(base, value)
    policy.save_pretrained(tmp_path / "saved")
    _eval(
        [f"--policy.path={tmp_path / 'saved'}", "--policy.mode=interval", "--policy.interval_steps=30"],
        tmp_path / "by_path",
    )


def test_value_head_records_the_demos_mean_start_as_home(demos, ckpts):
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset(REPO, root=demos)
    firsts = torch.stack([ds[int(i)]["observation.state"] for i in ds.meta.episodes["dataset_from_index"]])
    policy, _, _ = make_bgr(*ckpts)
    torch.testing.assert_close(torch.tensor(policy.value.config.start_state_mean), firsts.mean(0))
    torch.testing.assert_close(policy.make_controller(1).recovery.home[0], firsts.mean(0))


def test_lerobot_train_bgr_jointly_then_frozen_base(demos, ckpts, tmp_path):
    common = [
        sys.executable,
        "-m",
        "lerobot.scripts.lerobot_train",
        "--policy.type=bgr",
        f"--dataset.repo_id={REPO}",
        f"--dataset.root={demos}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--steps=4",
        "--batch_size=8",
        "--num_workers=0",
        "--log_freq=2",
        "--save_freq=4",
        "--env_eval_freq=0",
        "--wandb.enable=false",
        "--policy.value.value_inputs=state",
        *POINT_GEOMETRY_FLAGS,
    ]
    joint = [
        *common,
        f"--output_dir={tmp_path / 'joint'}",
        "--policy.base.horizon=16",
        "--policy.base.n_action_steps=8",
        "--policy.base.down_dims=[32,64,128]",
        '--policy.base.normalization_mapping={"STATE": "MIN_MAX", "ENV": "MIN_MAX", "ACTION": "MIN_MAX", '
        '"VISUAL": "MEAN_STD"}',
    ]
    res = subprocess.run(joint, capture_output=True, text=True, timeout=600, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-4000:]
    log = res.stdout + res.stderr
    assert "base_loss" in log and "value_loss" in log  # both losses are logged on their own
    ckpt = tmp_path / "joint" / "checkpoints" / "last" / "pretrained_model"
    loaded = BGRPolicy.from_pretrained(ckpt)
    assert loaded.value.config.episode_length_mean > 0  # the value head recorded the demo lengths

    base = ckpts[0]
    frozen = [*common, f"--output_dir={tmp_path / 'frozen'}", f"--policy.base_policy_path={base}"]
    res = subprocess.run(frozen, capture_output=True, text=True, timeout=600, env=CLI_ENV)
    assert res.returncode == 0, res.stderr[-4000:]
    assert "base_loss" not in res.stdout + res.stderr
    trained = BGRPolicy.from_pretrained(tmp_path / "frozen" / "checkpoints" / "last" / "pretrained_model")
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    original = DiffusionPolicy.from_pretrained(base)
    for (k, a), (_, b) in zip(original.state_dict().items(), trained.base.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, msg=k)


@pytest.mark.slow
def test_bgr_beats_base_on_blocked_goals_with_matched_seeds(tmp_path):
    """Trained tiny diffusion + value head; the test variant blocks 2 of 4 goals behind an invisible wall."""
    torch.set_num_threads(1)
    root = tmp_path / "demos"
    record_point_demos(root, episodes=120)
    base = make_checkpoint(tiny_diffusion_config(), root, tmp_path / "base", steps=2000)
    value = make_checkpoint(point_value_config(), root, tmp_path / "value", steps=600)
    seeds = list(range(100, 120))
    results = {}
    for mode in ("base", "bgr"):
        torch.manual_seed(0)
        policy, pre, post = make_bgr(base, value, mode=mode)
        results[mode] = evaluate(policy, pre, post, lambda: PointGoalsEnv(task="test"), seeds, horizon=150)
        if mode == "bgr":
            records = policy.telemetry
    rate = {m: np.mean([o.success for o in r]) for m, r in results.items()}
    assert rate["bgr"] >= rate["base"] + 0.2, rate
    bgr = results["bgr"]
    assert sum(o.recoveries for o in bgr) > 0  # it triggered on stuck envs and recovered
    # where attempts ended: one point per trigger, a success point exactly for the successes
    assert all(len(o.attempt_points) == o.recoveries and (o.success_point is not None) == o.success for o in bgr)
    delays = [d for o in bgr for d in o.detection_delays]
    # stuck at the wall -> triggered within about k (= 8) steps, and rarely without being stuck
    assert delays and np.median(delays) <= 8 + 4, delays
    # "unflagged" is an upper bound on false triggers (slow-but-fine attempts count too). Trained weights differ
    # across machines (float reductions), so the bound leaves room: CI saw 6 of 21, this machine fewer.
    assert sum(o.unflagged_triggers for o in bgr) <= 0.4 * sum(o.recoveries for o in bgr)
    # skew: after a failure, the executed chunks head away from the remembered failure point
    skewed = [r for r in records if r.chosen_candidate >= 0 and r.num_avoid > 0 and np.isfinite(r.min_distance)]
    assert skewed and np.median([r.min_distance for r in skewed]) > 0.05


def test_a_saved_open_loop_recovery_comes_back_as_the_retract_plan(ckpts, tmp_path):
    """recovery.mode=open_loop (the fixed retract plan, absolute end-effector actions) survives a save and load."""
    from lerobot_bgr.recovery import RetractRecovery

    policy, _, _ = make_bgr(*ckpts, mode="bgr_no_skew", recovery={"mode": "open_loop"})
    policy.save_pretrained(tmp_path / "saved")
    loaded = BGRPolicy.from_pretrained(tmp_path / "saved")
    assert loaded.config.recovery.mode == "open_loop" and loaded.config.config_version == 3
    assert isinstance(loaded.make_controller(1).recovery, RetractRecovery)


def test_inputs_the_robot_does_not_give_are_named_before_the_first_step(ckpts):
    """A state-only checkpoint on a robot without the privileged object state: the missing key and why, before
    any step, instead of a bare KeyError."""
    from lerobot.utils.constants import OBS_ENV_STATE

    policy, pre, post = make_bgr(*ckpts, mode="bgr")
    env = PointGoalsEnv(task="test")
    obs, _ = env.reset(seed=0)
    batch = pre({k: v for k, v in preprocess_observation({k: v[None] for k, v in obs.items()}).items()})
    assert OBS_ENV_STATE in policy.base.config.input_features  # the point base reads the goals' positions
    del batch[OBS_ENV_STATE]
    with pytest.raises(
        ValueError,
        match=r"read \['observation.environment_state'\], which the robot or env does "
        r"not give \(observation.environment_state is a simulator's privileged",
    ):
        policy.select_action(batch)
    assert policy.telemetry == []  # nothing ran


def test_telemetry_in_memory_is_bounded_and_the_file_keeps_every_record(ckpts, tmp_path, caplog):
    """A deployment that never resets (lerobot-rollout's base / sentry / highlight strategies) keeps at most
    telemetry_max_records step records in memory, the newest; telemetry_path has them all."""
    import logging

    path = tmp_path / "bgr.jsonl"
    policy, pre, post = make_bgr(*ckpts, mode="bgr", telemetry_max_records=5, telemetry_path=str(path))
    env = PointGoalsEnv(task="test")
    obs, _ = env.reset(seed=0)
    with caplog.at_level(logging.WARNING):
        for _ in range(12):
            batch = pre(preprocess_observation({k: v[None] for k, v in obs.items()}))
            action = post(policy.select_action(batch))
            obs, *_ = env.step(action[0].numpy())
    assert [r.step for r in policy.telemetry] == list(range(7, 12))
    assert caplog.text.count("dropping the oldest") == 1
    assert len(path.read_text().splitlines()) == 12
    with pytest.raises(ValueError, match="telemetry_max_records must be >= 1"):
        make_bgr(*ckpts, telemetry_max_records=0)


def test_a_config_saved_before_the_core_owned_its_options_still_loads():
    """``tests/fixtures/bgr_config_v2``: a bgr config.json (version 2) written by the plugin before ``skew`` and
    ``recovery`` became the core's own option types, with non-default choices in each part: it loads into them."""
    from pathlib import Path

    from lerobot_bgr.recovery_options import RecoveryOptions
    from lerobot_bgr.skew import SkewOptions
    from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig

    cfg = BGRConfig.from_pretrained(Path(__file__).parent / "fixtures" / "bgr_config_v2")
    cfg.validate()
    assert isinstance(cfg.skew, SkewOptions) and isinstance(cfg.recovery, RecoveryOptions)
    assert (cfg.skew.min_distance, cfg.skew.avoid, cfg.recovery.local_retries) == (0.05, "before_grasp", 1)
    opts = cfg.monitor_options()
    assert (opts.k, opts.stride, opts.judge, cfg.config_version) == (10, 2, "before_grasp", 2)
    # version 2 had a diffusion base with no "type" key: it reads as that diffusion base
    assert cfg.base.type == "diffusion" and cfg.base.horizon == 64


def test_the_base_is_chosen_by_type_and_saved_with_it(tmp_path):
    """``--policy.base.type`` picks any type with a sampler adapter (default diffusion, also without the flag when
    a base field is set); a saved config (version 3) records it; a type bgr cannot wrap is refused when the policy
    is built, naming what a base must provide."""
    import draccus

    from lerobot_policy_bgr.bgr.configuration_bgr import CONFIG_VERSION, BGRConfig

    def parse(*args):
        return draccus.parse(BGRConfig, args=list(args))

    assert parse().base.type == "diffusion" and parse().base.pretrained_backbone_weights is None
    assert parse("--base.horizon=8").base.type == "diffusion"
    chosen = parse("--base.type=multi_task_dit", "--base.objective=flow_matching", "--base.hidden_dim=64")
    assert (chosen.base.type, chosen.base.objective, chosen.base.hidden_dim) == ("multi_task_dit", "flow_matching", 64)
    chosen._save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["base"]["type"] == "multi_task_dit" and saved["config_version"] == CONFIG_VERSION == 3
    again = BGRConfig.from_pretrained(tmp_path)
    assert again.base.type == "multi_task_dit" and again.base.objective == "flow_matching"
    with pytest.raises(SystemExit):  # the CLI offers the wrappable types only: "invalid choice: 'act'"
        parse("--base.type=act")
    from lerobot.policies.act.configuration_act import ACTConfig

    with pytest.raises(ValueError, match="cannot wrap a 'act' base: it needs a policy that samples action chunks"):
        BGRConfig(device="cpu", base=ACTConfig(device="cpu")).validate()
    with pytest.raises(ValueError, match="base_noise_scheduler_type applies to a denoising base; this multi_task_dit"):
        parse(
            "--base.type=multi_task_dit", "--base.objective=flow_matching", "--base_noise_scheduler_type=DDIM"
        ).validate()
    steps = parse("--base.type=multi_task_dit", "--base.objective=flow_matching", "--base_num_inference_steps=7")
    steps.resolve_sub_configs()
    assert steps.base.num_integration_steps == 7  # a flow base counts integration steps
