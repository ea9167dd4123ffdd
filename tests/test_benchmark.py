"""`lerobot-bgr benchmark --preset smoke`: the whole pipeline's plumbing (not its numbers)."""

import json

import pytest
from conftest import copy_smoke_models
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_bgr_tools.attempts import (
    affordance_outcomes,
    attempt_gaps,
    attempt_lengths,
    attempt_outcomes,
    cut_successes,
    mean_attempt_gap,
)
from lerobot_bgr_tools.benchmark import METHODS
from lerobot_bgr_tools.benchmark_stats import matched_pairs, sign_test, wilson
from lerobot_bgr_tools.evaluate import EpisodeOutcome, summarize


def test_summary_is_over_model_seeds_and_counts_failures_as_horizon():
    a = [EpisodeOutcome(1, True, 30, 20, 1), EpisodeOutcome(2, False, 150, 100, 3)]
    b = [EpisodeOutcome(1, True, 10, 10, 0), EpisodeOutcome(2, True, 40, 30, 2)]
    s = summarize([a, b], horizon=100)
    assert s["success"]["mean"] == pytest.approx(0.75) and s["success"]["std"] == pytest.approx(0.3535, abs=1e-3)
    assert s["time_to_success"]["mean"] == pytest.approx(((20 + 100) / 2 + (10 + 30) / 2) / 2)
    assert s["time_to_success_with_recovery"]["mean"] == pytest.approx(((30 + 100) / 2 + (10 + 40) / 2) / 2)
    assert s["recoveries"]["mean"] == pytest.approx(1.5) and s["success"]["seeds"] == [1, 2]


def test_every_preset_names_variants_its_envs_accept():
    """Each preset's (env type, variant) pairs build an EnvConfig (a misspelt variant fails here, not an hour into
    a run), and the Franka presets evaluate every variant of the paper's comparison (Section 5.3)."""
    from lerobot_bgr_tools.benchmark_presets import PRESETS, TASKS
    from lerobot_bgr_tools.factory import env_config

    for name, preset in PRESETS.items():
        for env_type, variants in preset.tasks.items():
            assert env_type in TASKS, (name, env_type)
            for variant in variants:
                assert env_config(env_type, variant, **preset.env_options_of(env_type)).task == variant
        assert set(preset.env_options) <= set(preset.tasks), name  # options only for the preset's own tasks
    with pytest.raises(ValueError):
        env_config("bgr_caddy", "adversarial")
    # every preset past the smoke-sized ones evaluates each of its tasks on every variant the env itself defines
    import importlib

    from lerobot_bgr_envs.tasks import TASKS as REGISTRY

    for name, preset in PRESETS.items():
        if name.startswith("smoke"):
            continue
        for env_type, variants in preset.tasks.items():
            env_module = importlib.import_module(REGISTRY[env_type].env_class.split(":")[0])
            assert set(variants) == set(env_module.TASKS), (name, env_type)


def test_tasks_flag_runs_part_of_a_preset_and_names_a_task_it_lacks():
    from lerobot_bgr_tools.benchmark_presets import PRESETS, select_tasks

    peers = PRESETS["quick_peers"]
    assert select_tasks(peers, ["bgr_fetch"]).tasks == {"bgr_fetch": ("train", "test")}
    assert select_tasks(peers, None) is peers
    with pytest.raises(SystemExit, match="bgr_caddy not in this preset"):
        select_tasks(peers, ["bgr_caddy"])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 12), st.integers(0, 12))
def test_sign_test_matches_enumerating_every_sequence_of_discordant_pairs(wins, losses):
    n = wins + losses
    if n == 0:
        assert sign_test(0, 0) == 1.0
        return
    # brute force: the share of all 2^n win/loss sequences at least as far from n/2 as the one observed
    far = abs(wins - n / 2)
    extreme = sum(abs(bin(code).count("1") - n / 2) >= far - 1e-12 for code in range(2**n))
    assert sign_test(wins, losses) == pytest.approx(extreme / 2**n)
    assert sign_test(wins, losses) == sign_test(losses, wins)


def test_wilson_interval_against_known_values():
    # Wilson score intervals (z = 1.96): 0/10 -> [0, 0.2775], 5/10 -> [0.2366, 0.7634], 16/16 -> [0.8064, 1]
    assert wilson(0, 10) == (pytest.approx(0.0, abs=1e-12), pytest.approx(0.2775, abs=1e-4))
    assert wilson(5, 10) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    assert wilson(16, 16) == (pytest.approx(0.8064, abs=1e-4), pytest.approx(1.0))


def test_matched_pairs_and_attempt_gaps():
    def ep(seed, success, points=(), end=None):
        return {"seed": seed, "success": success, "attempt_points": [list(p) for p in points], "success_point": end}

    a = [[ep(1, True), ep(2, True), ep(3, False)], [ep(1, False)]]
    b = [[ep(1, True), ep(2, False), ep(3, True)], [ep(1, True)]]
    pr = matched_pairs(a, b)
    assert pr["only_a"] == [[0, 2]] and pr["only_b"] == [[0, 3], [1, 1]] and pr["both"] == 1 and pr["neither"] == 0
    assert pr["sign_test_p"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="same models and start states"):
        matched_pairs(a, [b[0]])
    # gaps are horizontal (x, y) and run through the attempts to the success point
    e = ep(1, True, [(0, 0, 0.9), (0.3, 0.4, 0.8)], end=(0.3, 0.5, 0.85))
    assert attempt_gaps(e) == pytest.approx([0.5, 0.1])
    assert attempt_gaps(ep(1, False, [(0, 0, 1)])) == []
    assert mean_attempt_gap([[e], [ep(2, False, [(0, 0, 0), (0, 0.2, 0)])]]) == (pytest.approx(0.8 / 3), 3)
    assert mean_attempt_gap([[ep(1, True)]]) == (None, 0)


def test_attempt_outcomes_split_first_attempts_from_retries():
    def ep(success, recoveries):
        return {"success": success, "recoveries": recoveries}

    per_model = [[ep(True, 0), ep(True, 2), ep(False, 3)], [ep(False, 0), ep(True, 1)]]
    # first attempts: 1 of 5 episodes solved without a recovery; retries: 2 successes over 2 + 3 + 1 recoveries
    assert attempt_outcomes(per_model) == {"first": [1, 5], "retries": [2, 6]}
    assert attempt_outcomes([[]]) == {"first": [0, 0], "retries": [0, 0]}


def test_attempt_lengths_and_cut_successes():
    # triggers at 30, 100, 150 with 20 recovery steps each (60 of 210 steps): attempts of 30, 50, 30 policy steps
    e = {"success": False, "steps": 210, "policy_steps": 150, "recoveries": 3, "trigger_steps": [30, 100, 150]}
    assert attempt_lengths(e) == [30.0, 50.0, 30.0]
    assert attempt_lengths(dict(e, trigger_steps=[], recoveries=0)) == []

    def ep(seed, success, steps, triggers=()):
        return {"seed": seed, "success": success, "steps": steps, "trigger_steps": list(triggers)}

    base = [[ep(1, True, 90), ep(2, True, 300), ep(3, False, 400)], [ep(1, True, 120)]]
    method = [[ep(1, True, 90), ep(2, True, 250, [80]), ep(3, True, 380, [50])], [ep(1, False, 500, [130])]]
    # seed 2 was solved by the base at 300 and triggered at 80; seed 3 the base failed; model 1 triggered too late
    assert cut_successes(method, base) == [(80, 300)]


def test_affordance_outcomes_assign_attempts_in_the_caddys_frame():
    import math

    from lerobot_bgr_envs.caddy_geometry import AFFORDANCES

    yaw, pos = math.radians(90), (0.1, -0.05)
    c, s_ = math.cos(yaw), math.sin(yaw)

    def world(name, dx=0.0, dy=0.0, z=0.95):  # caddy frame -> world, 1-2 cm off the affordance
        (x, y, _) = next(a.point for a in AFFORDANCES if a.name == name)
        x, y = x + dx, y + dy
        return [pos[0] + c * x - s_ * y, pos[1] + s_ * x + c * y, z]

    state = [*pos, 0.8, c, s_]
    failed = {"start_env_state": state, "attempt_points": [world("center_handle", 0.01), world("left_rim")],
              "success_point": None}  # fmt: skip
    solved = {"start_env_state": state, "attempt_points": [world("center_handle", dy=-0.02)],
              "success_point": world("right_end_handle", 0.01, 0.01)}  # fmt: skip
    out = affordance_outcomes([[failed], [solved]])
    assert out["center_handle"] == [0, 2] and out["left_rim"] == [0, 1] and out["right_end_handle"] == [1, 1]
    assert out["left_end_handle"] == out["right_rim"] == [0, 0]
    # the frame matters: read in the world frame (no yaw), the right end handle's point is nearest another one
    unrotated = dict(solved, start_env_state=[*pos, 0.8, 1.0, 0.0], attempt_points=[])
    assert affordance_outcomes([[unrotated]])["right_end_handle"] == [0, 0]
    with pytest.raises(ValueError, match="start_env_state"):
        affordance_outcomes([[dict(failed, start_env_state=[0.1, 0.2])]])


@pytest.mark.slow
@pytest.mark.parametrize(
    "preset,keys",
    [
        # CI runs this preset itself (README command 1); here it is a `full` test
        pytest.param("smoke", ["bgr_point/test"], marks=pytest.mark.full),
        # one task of each multi-task preset in CI (each task costs minutes on 2 cores): CaddyGrasp (its grasp
        # point figure) and Fetch; SimObjectLift and SO-101 go end to end in test_franka_pipeline / test_peer_envs
        # the strong preset's plumbing (checkpoints every few steps) on CaddyGrasp; smoke_franka's own code paths
        # are the same but for the checkpoints (its SimObjectLift half: test_franka_pipeline)
        ("smoke_strong", ["bgr_caddy/test"]),
        ("smoke_peers", ["bgr_fetch/test"]),
    ],
)
def test_smoke_benchmark_writes_results_table_and_figures(tmp_path, monkeypatch, preset, keys):
    from dataclasses import replace

    from lerobot_bgr_tools.benchmark_presets import PRESETS
    from lerobot_bgr_tools.cli import main

    full = PRESETS[preset]
    tasks = {k.split("/")[0]: (k.split("/")[1],) for k in keys}
    assert all(full.tasks[t] == v for t, v in tasks.items())  # the preset's own variants, only fewer tasks
    monkeypatch.setitem(PRESETS, preset, replace(full, tasks=tasks))

    assert main(["benchmark", "--preset", preset, "--output", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    for key in keys:
        for metric in ("success", "time_to_success", "recoveries"):
            per = results[metric][key]
            assert set(per) == set(METHODS)
            seeds = {tuple(per[m]["seeds"]) for m in METHODS}
            assert len(seeds) == 1  # matched pairs: every method saw the same start states
            assert all(per[m]["n_episodes"] == 2 for m in METHODS)
        assert all(0 <= results["success"][key][m]["mean"] <= 1 for m in METHODS)
        table = (tmp_path / "results.md").read_text()
        assert f"{key} success" in table and "bgr_no_skew" in table
        assert f"{key}, matched start states against `base`" in table
        assert (tmp_path / f"trace_{key.replace('/', '_')}.png").stat().st_size > 5_000
    for env_type in {k.split("/")[0] for k in keys}:
        (cal,) = results["calibration"][env_type].values()  # one model seed
        assert cal["seeds"] == [200_000, 200_001]  # its own start states, not the evaluation's
        assert 0 < cal["progress_ratio"] <= 1 and ("reason" in cal) == (cal["n_rollouts"] == 0)
        assert f"progress_ratio on {env_type}, calibrated on train" in table
        prov = results["provenance"]
        assert prov["start_states"] == {"first": 100_000, "count": 2, "purpose": "development"}
        assert prov["common_noise"] is True and prov["preset"] == preset and prov["commit"]
        # the base-quality gate, on its own held-out start states, before any BGR number
        (gate,) = results["gate"][env_type].values()
        (variant,) = {k.split("/")[1] for k in keys if k.startswith(env_type)}
        g = gate["variants"][variant]
        assert g["train_episodes"] == 2 and g["test_episodes"] == 2 and gate["passed"] == g["passed"]
        assert set(g["thresholds"]) == {"min_success", "min_single_attempt", "max_successes_cut",
                                        "min_failures_caught", "within"}  # fmt: skip
        assert g["progress_ratio"] == cal["progress_ratio"]  # the monitor as bgr runs it: calibrated
        assert f"{env_type}: base-quality gate on held-out start states" in table
        labelled = f"{env_type}/{variant} success (base below the gate" in table
        assert labelled == (not gate["passed"]) == bool(results["gate_label"][env_type])
    figs = ["success.png", "trigger_times.png"] + (
        ["grasp_points_bgr_caddy_test.png"] if preset == "smoke_strong" else []
    )
    for fig in figs:
        assert (tmp_path / fig).stat().st_size > 5_000
    if PRESETS[preset].save_freq:  # checkpoints along the way, so that a stopped run resumes
        from lerobot_bgr_tools.benchmark_training import model_dir, trained_step

        for part in ("base", "value"):
            run = model_dir(tmp_path, "bgr_caddy", 0) / part
            assert (run / "checkpoints" / "000003").is_dir() and trained_step(run) == 6
    if preset == "smoke":
        # the same run (demos and models reused) evaluated in one process: parallel workers change nothing
        # (--no-resume: rerun every evaluation rather than reuse the first run's kept ones)
        assert main(["benchmark", "--preset", preset, "--output", str(tmp_path), "--workers", "1", "--no-resume"]) == 0
        assert json.loads((tmp_path / "results.json").read_text())["episodes"] == results["episodes"]


@pytest.mark.parametrize("env_type,steps", [("bgr_caddy", 11), ("bgr_objectlift", 7)])
def test_base_steps_can_differ_per_task(tmp_path, monkeypatch, env_type, steps):
    from dataclasses import replace

    import lerobot_bgr_tools.collect
    from lerobot_bgr_tools import benchmark, benchmark_jobs, benchmark_training
    from lerobot_bgr_tools.benchmark_presets import PRESETS

    preset = replace(
        PRESETS["smoke_franka"],
        tasks={env_type: ("train",)},
        base_steps=7,
        base_steps_by_task={"bgr_caddy": 11},
        calibration_episodes=0,
    )
    trained = []

    class Evaluating(Exception):
        pass

    def fake_train(policy_type, data, out, n_steps, seed, extra, batch_size=64, **kw):
        trained.append((policy_type, n_steps))
        return out

    def fake_run_jobs(*args, **kwargs):
        raise Evaluating

    monkeypatch.setattr(lerobot_bgr_tools.collect, "collect", lambda request: None)
    monkeypatch.setattr(benchmark_training, "train_policy", fake_train)
    monkeypatch.setattr(benchmark_jobs, "run_jobs", fake_run_jobs)
    with pytest.raises(Evaluating):
        benchmark.benchmark(preset, tmp_path, resume=False)  # (no checkpoints to fingerprint for a job cache)
    assert trained == [("diffusion", steps), ("bgr_value", preset.value_steps)]


@pytest.mark.parametrize("gate_episodes", [2, 0])
def test_adversarial_objects_replace_the_built_in_split_in_the_gate_and_the_evaluation(
    tmp_path, monkeypatch, gate_episodes
):
    """``--adversarial-objects`` (select-adversarial's file): SimObjectLift's adversarial jobs, the gate's and the
    evaluation's, build their envs with its objects; every other job keeps its split."""
    from dataclasses import replace

    import lerobot_bgr_tools.collect
    from lerobot_bgr_envs.objects import candidate_pool
    from lerobot_bgr_tools import benchmark, benchmark_jobs, benchmark_training
    from lerobot_bgr_tools.benchmark_presets import PRESETS
    from lerobot_bgr_tools.factory import make_env_fn

    ids = [o.id for o in candidate_pool(3)[1:]]
    sel = tmp_path / "adversarial.json"
    sel.write_text(json.dumps({"base": "some/base", "selected": ids, "success": {}}))
    preset = replace(PRESETS["smoke_franka"], tasks={"bgr_objectlift": ("train", "adversarial")},
                     calibration_episodes=0, gate_episodes=gate_episodes)  # fmt: skip
    seen = []

    class Evaluating(Exception):
        pass

    def fake_run_jobs(jobs, *args, **kwargs):
        seen.extend(jobs)
        raise Evaluating

    monkeypatch.setattr(lerobot_bgr_tools.collect, "collect", lambda request: None)
    monkeypatch.setattr(benchmark_training, "train_policy", lambda *a, **kw: a[2])
    monkeypatch.setattr(benchmark_jobs, "run_jobs", fake_run_jobs)
    with pytest.raises(Evaluating):
        benchmark.benchmark(preset, tmp_path / "out", resume=False, adversarial_objects=sel)
    assert {j.variant for j in seen} == {"train", "adversarial"} and len(seen) == (2 if gate_episodes else 8)
    for job in seen:
        assert job.env_fields == ({"objects": ids} if job.variant == "adversarial" else {})
    env = make_env_fn("bgr_objectlift", "adversarial", **seen[-1].env_fields)()
    try:
        assert [o.id for o in env.objects] == ids
    finally:
        env.close()


def test_a_presets_env_options_reach_its_demos_and_every_job(tmp_path, monkeypatch):
    """``Preset.env_options`` (e.g. SO-101's ``reset_posture``): the demos are collected with them into a folder
    that names them, and the calibration's, the gate's and the evaluation's envs are built with them."""
    from dataclasses import replace

    import lerobot_bgr_tools.collect
    from lerobot_bgr_tools import benchmark, benchmark_jobs, benchmark_training
    from lerobot_bgr_tools.benchmark_presets import PRESETS
    from lerobot_bgr_tools.factory import make_env_fn

    preset = replace(PRESETS["smoke_peers"], tasks={"bgr_so101": ("train", "test")}, calibration_episodes=2,
                     gate_episodes=2, env_options={"bgr_so101": {"reset_posture": "settled"}})  # fmt: skip
    requests, seen = [], []

    class Evaluating(Exception):
        pass

    def fake_run_jobs(jobs, *args, **kwargs):
        seen.extend(jobs)
        raise Evaluating

    monkeypatch.setattr(lerobot_bgr_tools.collect, "collect", requests.append)
    monkeypatch.setattr(benchmark_training, "train_policy", lambda *a, **kw: a[2])
    monkeypatch.setattr(benchmark_jobs, "run_jobs", fake_run_jobs)
    with pytest.raises(Evaluating):
        benchmark.benchmark(preset, tmp_path / "out", resume=False)
    (req,) = requests
    assert req.env_options == {"reset_posture": "settled"} and req.root.name.endswith("_reset_posture-settled")
    assert seen and all(j.all_env_fields == {"reset_posture": "settled"} for j in seen)  # the calibration's jobs
    env = make_env_fn("bgr_so101", "test", **seen[0].all_env_fields)()
    assert env.reset_posture == "settled" and env.task == "test"
    plain = replace(preset, env_options={})
    assert benchmark_jobs.EvalJob(**{**vars(seen[0]), "preset": plain}).all_env_fields == {}


def test_adversarial_objects_are_checked_before_any_work(tmp_path):
    from lerobot_bgr_tools.benchmark import benchmark
    from lerobot_bgr_tools.benchmark_presets import PRESETS

    sel = tmp_path / "sel.json"
    sel.write_text(json.dumps({"selected": ["pool001_nosuchshape"]}))
    with pytest.raises(SystemExit, match="--adversarial-objects: .*unknown SimObjectLift object id"):
        benchmark(PRESETS["smoke_franka"], tmp_path / "out", adversarial_objects=sel)
    sel.write_text(json.dumps({"success": {}}))
    with pytest.raises(SystemExit, match="no 'selected' list"):
        benchmark(PRESETS["smoke_franka"], tmp_path / "out", adversarial_objects=sel)
    with pytest.raises(SystemExit, match="cannot read"):
        benchmark(PRESETS["smoke_franka"], tmp_path / "out", adversarial_objects=tmp_path / "missing.json")
    with pytest.raises(SystemExit, match="evaluates no bgr_objectlift adversarial variant"):
        benchmark(PRESETS["smoke"], tmp_path / "out", adversarial_objects=sel)
    assert not (tmp_path / "out").exists()


def test_runs_of_one_preset_over_disjoint_tasks_merge_into_one_table(tmp_path):
    """benchmarks/merge_results.py: two `--tasks` runs become one results.json; overlaps and other settings are
    refused."""

    from lerobot_bgr_tools.studies import merge_results as mod

    def run(env, tasks, lr="1e-3"):
        per_key = {k: {f"{env}/test": {m: {"mean": 0.5, "std": 0.0} for m in METHODS}} for k in mod.PER_KEY}
        per_key["episodes"] = {f"{env}/test": {m: [[]] for m in METHODS}}
        return {"preset": "quick_peers", "config": {"tasks": tasks, "lr": lr}, **per_key,
                "calibration": {env: {}}, "expert_mean_length": {env: 40.0}, "wall_s": 10.0}  # fmt: skip

    a, b = run("bgr_so101", "{'bgr_so101': ('test',)}"), run("bgr_fetch", "{'bgr_fetch': ('test',)}")
    merged = mod.merge([a, b])
    assert set(merged["success"]) == {"bgr_so101/test", "bgr_fetch/test"} and merged["wall_s"] == 20.0
    assert merged["expert_mean_length"] == {"bgr_so101": 40.0, "bgr_fetch": 40.0}
    assert [p["tasks"] for p in merged["parts"]] == [["bgr_so101"], ["bgr_fetch"]]
    with pytest.raises(SystemExit, match="appear in more than one run"):
        mod.merge([a, a])
    with pytest.raises(SystemExit, match=r"differ in preset or settings \(\['lr'\]\)"):
        mod.merge([a, run("bgr_fetch", "{}", lr="1e-4")])


def test_runs_of_one_preset_over_disjoint_model_seeds_merge_as_one_run_of_both():
    """``--model-seeds 0`` and ``--model-seeds 1`` run apart (the strong held-out plan): merged, the episodes sit in
    model-seed order, every summary is the one a run of both seeds computes, calibration and gate are joined per
    model seed and the gate label names the seed below it; overlapping seeds, other settings, other start states or
    other adversarial objects are refused."""
    import random

    from lerobot_bgr_tools.benchmark_presets import PRESETS
    from lerobot_bgr_tools.studies import merge_results as mod

    rng = random.Random(0)
    key, horizon = "bgr_caddy/test", PRESETS["strong_40k"].horizon_of("bgr_caddy")

    def episodes():
        return [EpisodeOutcome(seed=700000 + i, success=(ok := rng.random() < 0.6), steps=(n := rng.randint(60, 200)),
                               policy_steps=n, recoveries=int(not ok)).to_dict() for i in range(8)]  # fmt: skip

    def run(seed, passed, block=700000):
        eps = {m: [episodes()] for m in METHODS}
        summary = {m: summarize([[EpisodeOutcome(**e) for e in eps[m][0]]], horizon) for m in METHODS}
        return {
            "preset": "strong_40k",
            "config": {"model_seeds": str((seed,)), "episodes": "64"},
            **{metric: {key: {m: summary[m][metric] for m in METHODS}} for metric in summary[METHODS[0]]},
            "episodes": {key: eps},
            "calibration": {"bgr_caddy": {str(seed): {"progress_ratio": 0.8}}},
            "gate": {"bgr_caddy": {str(seed): {"passed": passed}}},
            "gate_label": {"bgr_caddy": "" if passed else f"base below the gate (model seeds [{seed}])"},
            "expert_mean_length": {"bgr_caddy": 101.0},
            "provenance": {"commit": f"c{seed}", "start_states": {"first": block, "count": 64, "purpose": "held-out"}},
            "wall_s": 5.0,
        }

    one, zero = run(1, True), run(0, False)
    merged = mod.merge([one, zero])  # in either order
    for m in METHODS:
        assert merged["episodes"][key][m] == zero["episodes"][key][m] + one["episodes"][key][m]
        both = summarize([[EpisodeOutcome(**e) for e in eps] for eps in merged["episodes"][key][m]], horizon)
        assert merged["success"][key][m] == both["success"] and both["success"]["n_models"] == 2
    assert merged["config"]["model_seeds"] == "(0, 1)" and set(merged["calibration"]["bgr_caddy"]) == {"0", "1"}
    assert merged["gate_label"]["bgr_caddy"] == "base below the gate (model seeds [0])"
    assert merged["provenance"]["start_states"]["purpose"] == "held-out" and "commit" not in merged["provenance"]
    assert [p["model_seeds"] for p in merged["parts"]] == [[0], [1]]
    with pytest.raises(SystemExit, match="different start states"):
        mod.merge([zero, run(1, True, block=100000)])
    with pytest.raises(SystemExit, match="appears in more than one run"):
        mod.merge_model_seeds([zero, run(0, True)])
    other = run(1, True)
    other["config"]["episodes"] = "32"
    with pytest.raises(SystemExit, match=r"differ in preset or settings \(\['episodes'\]\)"):
        mod.merge([zero, other])
    # runs on the searched adversarial objects merge only on the same objects; each run's record is kept
    selection = {"file": "sel.json", "base": "seed0/base", "selected": ["pool004_milk", "pool007_tee"]}
    zero["provenance"]["adversarial_objects"] = selection
    one["provenance"]["adversarial_objects"] = {**selection, "file": "elsewhere/sel.json"}
    merged = mod.merge([zero, one])
    assert [s["file"] for s in merged["provenance"]["adversarial_objects"]] == ["sel.json", "elsewhere/sel.json"]
    one["provenance"]["adversarial_objects"] = {**selection, "selected": ["pool004_milk", "pool009_box"]}
    with pytest.raises(SystemExit, match="different adversarial objects"):
        mod.merge([zero, one])
    del one["provenance"]["adversarial_objects"]
    with pytest.raises(SystemExit, match="different adversarial objects"):
        mod.merge([zero, one])


def test_train_workers_reads_the_last_logged_interval(tmp_path):
    """benchmarks/train_workers.py times each setting from lerobot-train's own last periodic line."""

    from lerobot_bgr_tools.studies import train_workers as mod

    log = tmp_path / "base.log"
    log.write_text("step:40 loss:0.3 updt_s:0.573 data_s:0.193 smpl\nstep:80 loss:0.2 updt_s:0.231 data_s:0.004\n")
    assert mod.last_interval(log) == (0.231, 0.004)
    log.write_text("Traceback: no steps\n")
    with pytest.raises(ValueError, match="has no 'updt_s"):
        mod.last_interval(log)


@pytest.mark.slow
def test_a_stopped_training_resumes_from_its_last_checkpoint(tmp_path):
    """train_policy with save_freq: a run stopped after a checkpoint resumes there (LeRobot's --resume: the
    optimizer and data order come back) and trains the remaining steps; a finished run is reused; more steps
    continue it."""
    import os

    from point_policies import record_point_demos
    from safetensors.torch import load_file

    from lerobot_bgr_tools.benchmark_presets import PRESETS
    from lerobot_bgr_tools.benchmark_training import train_policy, trained_step

    record_point_demos(tmp_path / "demos", episodes=4)
    args = ("diffusion", tmp_path / "demos")
    kw = {"extra": PRESETS["smoke"].base_args, "batch_size": 8, "num_workers": 0, "save_freq": 2}
    stopped = tmp_path / "stopped"
    train_policy(*args, stopped, 4, 0, **kw)
    # as if killed between its checkpoints at steps 2 and 4: `last` still points at step 2
    ckpts = stopped / "checkpoints"
    import shutil

    shutil.rmtree(ckpts / "000004")
    (ckpts / "last").unlink()
    os.symlink("000002", ckpts / "last")
    assert trained_step(stopped) == 2
    at_2 = load_file(ckpts / "000002" / "pretrained_model" / "model.safetensors")
    resumed = train_policy(*args, stopped, 4, 0, **kw)
    log = (tmp_path / "stopped.log").read_text()
    assert "Resuming data order" in log
    assert trained_step(stopped) == 4
    at_4 = load_file(resumed / "model.safetensors")
    assert at_4.keys() == at_2.keys() and any((at_4[k] != at_2[k]).any() for k in at_2)  # it trained on
    before = (resumed / "model.safetensors").stat().st_mtime_ns
    train_policy(*args, stopped, 4, 0, **kw)  # finished: reused, not retrained
    assert (resumed / "model.safetensors").stat().st_mtime_ns == before
    train_policy(*args, stopped, 6, 0, **kw)  # asked for more: continues from step 4
    assert trained_step(stopped) == 6 and (ckpts / "000006").is_dir()


def test_variants_flag_keeps_part_of_each_task_and_names_a_variant_none_has():
    from lerobot_bgr_tools.benchmark_presets import PRESETS, select_variants

    strong = PRESETS["strong"]
    assert select_variants(strong, None) is strong
    kept = select_variants(strong, ["test", "train"])
    assert kept.tasks == {"bgr_caddy": ("train", "test"), "bgr_objectlift": ("train", "test")}
    assert select_variants(strong, ["adversarial", "train"]).tasks["bgr_objectlift"] == ("train", "adversarial")
    with pytest.raises(SystemExit, match="--variants: hidden not in this run's tasks"):
        select_variants(strong, ["hidden"])
    with pytest.raises(SystemExit, match="--variants: bgr_caddy would keep none of its variants"):
        select_variants(strong, ["adversarial"])


def test_model_seeds_flag_keeps_part_of_a_preset_and_names_a_seed_it_lacks():
    from lerobot_bgr_tools.benchmark_presets import PRESETS, select_model_seeds

    strong = PRESETS["strong"]
    assert select_model_seeds(strong, [1]).model_seeds == (1,)
    assert select_model_seeds(strong, None) is strong
    with pytest.raises(SystemExit, match=r"\[5\] not in this preset"):
        select_model_seeds(strong, [5])


@pytest.mark.slow
def test_gate_only_stops_after_the_gate_with_no_bgr_number(tmp_path, smoke_point_bench):
    from lerobot_bgr_tools.cli import main

    copy_smoke_models(smoke_point_bench, tmp_path)  # trained once per test run
    data = str(smoke_point_bench / "data")
    assert main(["benchmark", "--preset", "smoke", "--output", str(tmp_path), "--data-root", data, "--gate-only"]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    (gate,) = results["gate"]["bgr_point"].values()
    assert gate["variants"]["test"]["train_episodes"] == 2 and "passed" in gate
    assert "calibration" in results and not results["success"] and not results["episodes"]
    assert "bgr_point: base-quality gate" in (tmp_path / "results.md").read_text()


def test_the_report_pairs_methods_pooled_and_per_model_seed_with_the_sign_test():
    """The pre-registered analysis (benchmarks/results/strong/plan.md): discordant pairs by (model seed, start
    state), the exact sign test on the pooled pairs, each seed's own counts, and Wilson intervals pooled."""
    from lerobot_bgr_tools.benchmark_report import paired_cell, pooled_success

    def eps(wins):
        return [{"seed": s, "success": w} for s, w in enumerate(wins)]

    per = {"bgr": [eps([1, 1, 1, 0]), eps([1, 1, 0, 0])], "base": [eps([0, 0, 1, 0]), eps([0, 1, 0, 1])]}
    assert pooled_success(per["bgr"]) == (5, 8)
    cell = paired_cell(per, "bgr", "base")
    # seed 0: bgr alone solved 2, base alone 0; seed 1: 1 / 1 -> pooled 3 / 1, p = 2 * (1 + 4) / 16
    assert cell == f"`bgr` vs `base` 3 / 1 (p = {sign_test(3, 1):.3g}) [model 0: 2 / 0; model 1: 1 / 1]"
    assert sign_test(3, 1) == pytest.approx(0.625)


def test_the_report_states_the_realised_false_trigger_rate_from_the_gate_and_the_evaluation():
    """Of the rollouts the base solved, those the shipped monitor fired on: the gate's replayed train successes
    (its ``cut_seeds``) and the evaluation's start states where ``bgr`` first triggered before the base's
    success step; a trigger after that step, or on a start state the base failed, is no false trigger."""
    from lerobot_bgr_tools.benchmark_report import false_trigger_lines, realised_false_triggers

    def ep(seed, success, steps, triggers=()):
        return {"seed": seed, "success": success, "steps": steps, "trigger_steps": list(triggers)}

    gate = {"variants": {"test": {"success": 0.75, "train_episodes": 8, "cut_seeds": [400003], "successes_cut": 1 / 6}}}
    base = [[ep(0, True, 30), ep(1, True, 30), ep(2, True, 30), ep(3, False, 200)]]
    bgr = [[ep(0, True, 50, [12]), ep(1, True, 30, [31]), ep(2, True, 30), ep(3, True, 120, [40])]]
    results = {
        "gate": {"bgr_fetch": {"0": gate}},
        "episodes": {"bgr_fetch/train": {"base": base, "bgr": bgr}},
        "provenance": {"common_noise": True},
    }
    assert realised_false_triggers(results) == {"bgr_fetch": {"gate": [1, 6], "train": [1, 3], "pooled": [2, 9]}}
    (line,) = [x for x in false_trigger_lines(results) if x]
    assert "gate 1/6 = 0.17" in line and "train 1/3 = 0.33" in line and "pooled 2/9 = 0.22 [0.06, 0.55]" in line
    # without common noise bgr's first attempt is not the base's rollout: only the gate's replay counts
    results["provenance"]["common_noise"] = False
    assert realised_false_triggers(results) == {"bgr_fetch": {"gate": [1, 6], "pooled": [1, 6]}}


def test_shards_split_whole_evaluation_batches():
    from lerobot_bgr_tools.benchmark_jobs import parse_shard, shard_seeds

    seeds = list(range(10))
    assert shard_seeds(seeds, 3, (0, 2)) == [0, 1, 2, 6, 7, 8] and shard_seeds(seeds, 3, (1, 2)) == [3, 4, 5, 9]
    assert sorted(shard_seeds(seeds, 3, (0, 2)) + shard_seeds(seeds, 3, (1, 2))) == seeds
    assert shard_seeds(seeds, 3, None) == seeds and parse_shard("1/4") == (1, 4)
    for bad in ("2/2", "x/2", "1"):
        with pytest.raises(Exception, match="--shard"):
            parse_shard(bad)


def test_shards_without_common_noise_are_refused_before_any_work(tmp_path):
    """Without common noise an episode's noise depends on the episodes its job ran before it: refused at once."""
    from lerobot_bgr_tools.benchmark import benchmark
    from lerobot_bgr_tools.benchmark_presets import PRESETS

    with pytest.raises(SystemExit, match="--shard needs common noise"):
        benchmark(PRESETS["smoke"], tmp_path / "out", shard=(0, 2), common_noise=False)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_two_shards_merged_give_the_episodes_of_one_run(tmp_path, smoke_point_bench):
    """``--shard 0/2`` and ``--shard 1/2`` (each its own output, the same demos and models), merged by
    merge_results, equal a one-process run field for field in ``episodes`` and in every summary."""
    from dataclasses import replace

    from lerobot_bgr_tools.benchmark import benchmark
    from lerobot_bgr_tools.benchmark_presets import PRESETS
    from lerobot_bgr_tools.studies.merge_results import merge

    preset = replace(PRESETS["smoke"], episodes=4)  # two evaluation batches of 2
    data = smoke_point_bench / "data"  # the demos and models trained once per test run
    whole = benchmark(preset, copy_smoke_models(smoke_point_bench, tmp_path / "whole"), preset_name="smoke",
                      workers=1, data_root=data)  # fmt: skip
    shards = []
    for i in (1, 0):  # in either order
        out = copy_smoke_models(smoke_point_bench, tmp_path / f"shard{i}")
        shards.append(benchmark(preset, out, preset_name="smoke", workers=1, data_root=data, shard=(i, 2)))
    assert {len(s["episodes"]["bgr_point/test"]["base"][0]) for s in shards} == {2}
    merged = merge(shards)
    assert merged["episodes"] == whole["episodes"]
    for metric in ("success", "time_to_success", "recoveries", "detection_delay"):
        assert merged[metric] == whole[metric], metric
    with pytest.raises(SystemExit, match="need each of 0/2 .. 1/2 once"):
        merge([shards[0], shards[0]])


@pytest.mark.slow
def test_the_ray_executor_gives_the_episodes_of_a_local_run(tmp_path, smoke_point_bench):
    """``--executor ray`` (a local Ray of 2 CPUs; the ``ray`` extra, which CI installs): the same jobs as Ray tasks
    give the local pool's episodes field for field."""
    from dataclasses import replace

    import ray  # noqa: F401  (the extra is installed wherever this suite runs: no skip)

    from lerobot_bgr_tools.benchmark import benchmark
    from lerobot_bgr_tools.benchmark_presets import PRESETS

    preset = replace(PRESETS["smoke"], episodes=4)
    data = smoke_point_bench / "data"  # the demos and models trained once per test run
    local = benchmark(preset, copy_smoke_models(smoke_point_bench, tmp_path / "local"), preset_name="smoke",
                      workers=2, data_root=data)  # fmt: skip
    on_ray = benchmark(preset, copy_smoke_models(smoke_point_bench, tmp_path / "ray"), preset_name="smoke",
                       workers=2, executor="ray", data_root=data)  # fmt: skip
    assert on_ray["episodes"] == local["episodes"] and on_ray["calibration"] == local["calibration"]
    assert on_ray["gate"] == local["gate"]


@pytest.mark.slow
def test_a_local_ray_runs_its_jobs_at_the_local_pools_priority():
    """Ray's workers default to nice 15, which starves them beside any other job; the local Ray that
    ``--executor ray`` starts runs them at nice 0, as the local process pool."""
    import os
    from dataclasses import dataclass

    from lerobot_bgr_tools.benchmark_jobs import run_jobs_ray

    @dataclass
    class NiceJob:  # the parts of an EvalJob that run_jobs_ray reads
        key: int
        method: str = "base"
        env_type: str = "bgr_point"
        eval_seeds: tuple = (0,)

        def __call__(self):
            return os.nice(0)

    assert set(run_jobs_ray([NiceJob(0), NiceJob(1)], workers=2).values()) == {os.nice(0)}


def test_a_run_trained_past_the_presets_steps_stands_in_only_with_its_checkpoint_at_those_steps(tmp_path):
    """``strong`` after ``strong_40k`` continued its base: the 20000-step checkpoint is used, never the longer one;
    without one at the asked step the run is refused (nothing is trained)."""
    import os

    from lerobot_bgr_tools.benchmark_training import train_policy

    run = tmp_path / "base"
    for step in (2, 4):
        (run / "checkpoints" / f"{step:06d}" / "pretrained_model").mkdir(parents=True)
        state = run / "checkpoints" / f"{step:06d}" / "training_state"
        state.mkdir()
        (state / "training_step.json").write_text(json.dumps({"step": step}))
    os.symlink("000004", run / "checkpoints" / "last")
    args = ("diffusion", tmp_path / "no-demos-needed", run)
    assert train_policy(*args, 2, 0, ()) == run / "checkpoints" / "000002" / "pretrained_model"
    assert train_policy(*args, 4, 0, ()) == run / "checkpoints" / "last" / "pretrained_model"
    with pytest.raises(SystemExit, match="trained to step 4, past the 3 asked, and keeps no checkpoint at step 3"):
        train_policy(*args, 3, 0, ())


def test_overhead_medians_pair_each_setting_across_runs(tmp_path):
    """benchmarks/select_action_overhead.py --median-of: per setting, the median of the runs' own paired ratios,
    each run's beside it; runs of other setting lists are refused."""
    from lerobot_bgr_tools.studies import select_action_overhead as mod

    def run(name, ratios):
        rows = [{"base": "diffusion", "obs": "pixels2", "sampler": "DDIM-10", "envs": 1, "setting": s, "x_bare": x}
                for s, x in ratios.items()]  # fmt: skip
        (tmp_path / name).mkdir()
        (tmp_path / name / "overhead.json").write_text(json.dumps({"rows": rows}))
        return tmp_path / name

    runs = [run(f"r{i}", {"bare diffusion": 1.0, "after failure, N=10": x}) for i, x in enumerate((4.5, 4.8, 4.6))]
    table = mod.median_of(runs)
    assert "| diffusion | pixels2 | DDIM-10 | 1 | after failure, N=10 | 4.60× | 4.50×, 4.80×, 4.60× |" in table
    with pytest.raises(SystemExit, match="not in every run"):
        mod.median_of([*runs, run("other", {"bare diffusion": 1.0})])
