"""``lerobot-bgr calibrate --shadow``: ``progress_ratio`` from a shadow run's telemetry (``--policy.judge=never``)."""

import json
import math
import subprocess
import sys

import pytest

from lerobot_bgr.telemetry import StepRecord
from lerobot_bgr_tools.shadow import read_shadow_log, shadow_scores, successful_episodes


def write_log(path, episodes, env_index=0, threshold=0.2, extra=None):
    """One JSON line per step, as TelemetryFile writes them: ``episodes`` holds each episode's upper bounds."""
    with open(path, "a") as f:
        for e, bounds in enumerate(episodes):
            for t, ub in enumerate(bounds):
                rec = StepRecord(env_index, t, 0.5, ub, threshold, False, False, **(extra or {}).get((e, t), {}))
                f.write(json.dumps({"episode": e, **rec.to_dict()}) + "\n")
    return path


def test_a_shadow_logs_score_is_its_smallest_judged_upper_bound_over_k_times_rate(tmp_path):
    """k 4, rate 0.05: a step's bound over 0.2 is the ratio above which the monitor would have cut there; NaN
    steps (the monitor not yet holding k values) never count, and a judge rule counts only its steps."""
    nan = math.nan
    grasped = {(0, t): {"grasped": True} for t in (5, 6)}
    log = write_log(tmp_path / "shadow.jsonl", [[nan] * 4 + [0.3, 0.1, 0.05], [nan, nan], [nan] * 4 + [0.5]],
                    extra=grasped)  # fmt: skip
    episodes = read_shadow_log(log)
    assert [len(e) for e in episodes] == [7, 2, 5]
    assert shadow_scores(episodes, k=4, rate=0.05) == pytest.approx([0.25, math.inf, 2.5])
    # before_grasp: episode 0's grasped steps 5 and 6 are not judged, so its score is step 4's
    assert shadow_scores(episodes, k=4, rate=0.05, judge="before_grasp") == pytest.approx([1.5, math.inf, 2.5])


def test_a_log_that_is_not_one_shadow_run_is_refused_naming_why(tmp_path):
    cut = write_log(tmp_path / "cut.jsonl", [[0.3, 0.1]])
    lines = cut.read_text().splitlines()
    lines[1] = lines[1].replace('"triggered": false', '"triggered": true')
    cut.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="not a shadow run; record one with --policy.judge=never"):
        read_shadow_log(cut)
    twice = write_log(tmp_path / "twice.jsonl", [[0.3, 0.1]])
    write_log(twice, [[0.3, 0.1]])  # a second run appended to the same file
    with pytest.raises(ValueError, match="appended to by two runs"):
        read_shadow_log(twice)
    batched = write_log(tmp_path / "batched.jsonl", [[0.3]])
    write_log(batched, [[0.3]], env_index=1)
    with pytest.raises(ValueError, match="--eval.batch_size=1"):
        read_shadow_log(batched)
    (tmp_path / "junk.jsonl").write_text('{"episode": 0}\n')
    with pytest.raises(ValueError, match="junk.jsonl:1 is not a bgr telemetry record"):
        read_shadow_log(tmp_path / "junk.jsonl")


def test_successful_episodes_from_a_list_or_lerobot_evals_eval_info(tmp_path):
    assert successful_episodes("0,2,5-7", 8) == [0, 2, 5, 6, 7] and successful_episodes("all", 3) == [0, 1, 2]
    with pytest.raises(ValueError, match=r"\[9\] not among the shadow log's episodes 0..7"):
        successful_episodes("1,9", 8)
    with pytest.raises(ValueError, match="'x' is not an index"):
        successful_episodes("1,x", 8)
    rows = [{"episode_ix": i, "sum_reward": 0.0, "max_reward": 0.0, "success": i % 2 == 0, "seed": i} for i in range(4)]
    info = tmp_path / "eval_info.json"
    info.write_text(json.dumps({"per_episode": rows, "aggregated": {}}))
    assert successful_episodes(str(info), 4) == [0, 2]
    with pytest.raises(ValueError, match="holds 4 episodes, the shadow log 5"):
        successful_episodes(str(info), 5)


@pytest.mark.slow
def test_calibrating_from_a_shadow_run_gives_the_scores_of_its_value_traces(tmp_path):
    """A shadow run of the point env (judge=never, its value distributions recorded too): the scores the CLI reads
    from its telemetry equal :func:`~lerobot_bgr.calibration.rollout_scores` of its value traces, so the ratio is
    the one a calibration from those rollouts would pick; the monitor of another k is refused."""
    from point_policies import POINT_GEOMETRY, make_bgr, untrained_checkpoints

    from lerobot_bgr.calibration import rollout_scores
    from lerobot_bgr_tools.bundle import bundle
    from lerobot_bgr_tools.evaluate import evaluate
    from lerobot_bgr_tools.factory import make_env_fn

    base, value = untrained_checkpoints(tmp_path)
    log, traces = tmp_path / "shadow.jsonl", []
    policy, pre, post = make_bgr(base, value, mode="bgr_no_skew", judge="never", telemetry_path=str(log),
                                 record_values=True)  # fmt: skip
    outcomes = evaluate(policy, pre, post, make_env_fn("bgr_point", "train"), list(range(4)), horizon=24,
                        batch_size=1, value_traces=traces)  # fmt: skip
    assert [len(e) for e in read_shadow_log(log)] == [o.steps for o in outcomes]
    m = policy.monitor_kwargs()
    expected = rollout_scores(traces, m["k"], m["n_std"], m["expected_progress_per_step"])
    ckpt = bundle(str(base), str(value), tmp_path / "bgr", "absolute_ee", dict(POINT_GEOMETRY))
    cal = tmp_path / "cal.json"
    cmd = [sys.executable, "-m", "lerobot_bgr_tools.cli", "calibrate", "--shadow", str(log), "--policy", str(ckpt),
           "--successful-episodes", "all", "--target-false-trigger-rate", "none", "--out", str(cal)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    record = json.loads(cal.read_text())
    assert record["per_rollout_min_ratio"] == pytest.approx(expected, rel=1e-5)
    assert record["shadow_progress_ratio"] == pytest.approx(1.0) and record["k"] == m["k"]
    assert "progress_ratio" in proc.stdout
    other = bundle(str(base), str(value), tmp_path / "bgr_k16", "absolute_ee", {**POINT_GEOMETRY, "k": 16})
    proc = subprocess.run([*cmd[:7], str(other), *cmd[8:]], capture_output=True, text=True)
    assert proc.returncode != 0 and "not written by this checkpoint's monitor" in proc.stderr
    proc = subprocess.run([*cmd, "--env", "bgr_point"], capture_output=True, text=True)
    assert proc.returncode != 0 and "drop --env" in proc.stderr
