"""benchmarks/ablation.py: variants of a method on one benchmark's models and matched start states, each paired
with the first."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_script(name: str):
    return importlib.import_module(f"lerobot_bgr_tools.studies.{name}")


def load_ablation():
    return load_script("ablation")


def test_a_variant_names_a_method_and_nested_overrides():
    parse = load_ablation().parse_variant
    assert parse("paper=bgr") == ("paper", "bgr", {})
    name, method, over = parse("fast=bgr:candidate_num_inference_steps=5;skew.points=heading;skew.heading_gain=0.5")
    assert (name, method) == ("fast", "bgr")
    assert over == {"candidate_num_inference_steps": 5, "skew": {"points": "heading", "heading_gain": 0.5}}
    with pytest.raises(ValueError, match="unknown method 'bgrr'"):
        parse("x=bgrr")
    with pytest.raises(ValueError, match="'k' is not field=value"):
        parse("x=bgr:k")
    with pytest.raises(ValueError, match="expected name=method"):
        parse("bgr")


def test_the_calibrated_ratio_comes_from_a_benchmark_or_a_calibrate_record():
    ratio = load_ablation().calibrated_ratio
    bench = {"calibration": {"bgr_caddy": {"0": {"progress_ratio": 0.4}}}, "preset": "quick"}
    assert ratio(bench, "bgr_caddy", 0) == 0.4
    assert ratio(bench, "bgr_caddy", 1) is None and ratio(bench, "bgr_objectlift", 0) is None
    record = {"env": "bgr_objectlift", "progress_ratio": 0.595, "target_false_trigger_rate": 0.2}
    assert ratio(record, "bgr_objectlift", 0) == 0.595
    with pytest.raises(ValueError, match="is for 'bgr_objectlift', not 'bgr_caddy'"):
        ratio(record, "bgr_caddy", 0)
    assert ratio({}, "bgr_caddy", 0) is None


@pytest.fixture(scope="module")
def smoke_bench(smoke_point_bench):
    """A benchmark's models/ layout for the smoke preset on PointGoals, without its evaluation (the run's shared
    smoke models: ablation.py only reads a --bench)."""
    return smoke_point_bench


def ablation_cmd(bench, *flags):
    return [sys.executable, str(ROOT / "benchmarks" / "ablation.py"), "--bench", str(bench), "--preset", "smoke",
            "--env", "bgr_point", "--variant", "test", "--workers", "1", *flags]  # fmt: skip


@pytest.mark.slow
def test_two_ablation_shards_merged_give_the_report_of_one_run(smoke_bench, tmp_path):
    """``--shard 0/2`` and ``--shard 1/2`` of one ablation (common noise), joined by merge_results, equal a
    one-process run in every episode and every paired count; shards without common noise, a shard missing or
    given twice are refused."""
    variants = ["--variants", "paper=bgr", "often=interval:interval_steps=5"]
    common = ["--episodes", "4", "--common-noise", *variants]
    whole = tmp_path / "whole.json"
    proc = subprocess.run(ablation_cmd(smoke_bench, *common, "--model-seeds", "0", "--out", str(whole)),
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    shards = []
    for i in (1, 0):
        shards.append(tmp_path / f"shard{i}.json")
        proc = subprocess.run(ablation_cmd(smoke_bench, *common, "--shard", f"{i}/2", "--out", str(shards[-1])),
                              capture_output=True, text=True)  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
    assert [len(json.loads(f.read_text())["seeds"]) for f in shards] == [2, 2]
    merge = [sys.executable, str(ROOT / "benchmarks" / "merge_results.py"), "--out", str(tmp_path / "merged.json")]
    proc = subprocess.run([*merge, *map(str, shards)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    one, merged = json.loads(whole.read_text()), json.loads((tmp_path / "merged.json").read_text())
    assert merged["episodes"] == one["episodes"] and merged["results"] == one["results"]
    assert merged["seeds"] == one["seeds"] == [300_000, 300_001, 300_002, 300_003]
    assert "| often |" in proc.stdout
    mod = load_ablation()  # the refusals, before any evaluation: in-process
    with pytest.raises(SystemExit, match="need each of 0/2 .. 1/2 once"):
        mod.merge_shards([json.loads(shards[0].read_text())] * 2)
    ref = [mod.parse_variant(v) for v in variants[1:]]
    with pytest.raises(ValueError, match="--shard needs --common-noise"):
        mod.ablation(smoke_bench, "smoke", "bgr_point", "test", ref, bench_record={}, episodes=4, shard=(0, 2))
    with pytest.raises(ValueError, match=r"--model-seeds: \[5\] not in preset smoke"):
        mod.ablation(smoke_bench, "smoke", "bgr_point", "test", ref, bench_record={}, model_seeds=[5])


@pytest.mark.slow
def test_variants_run_on_the_same_start_states_with_their_overrides(smoke_bench, tmp_path):
    bench = smoke_bench
    out = tmp_path / "ablation.json"
    from lerobot_bgr_tools.benchmark_training import trained_checkpoints

    value = trained_checkpoints(bench, "bgr_point", 0)[1]  # the same head named as another variant's value head
    cmd = [sys.executable, str(ROOT / "benchmarks" / "ablation.py"), "--bench", str(bench), "--preset", "smoke",
           "--env", "bgr_point",
           "--variant", "test", "--episodes", "3", "--workers", "1", "--out", str(out),
           "--variants", "plain=interval:interval_steps=400", "often=interval:interval_steps=5",
           f"often_v=interval:interval_steps=5;value_policy_path={value}"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(out.read_text())
    assert report["variants"]["often"] == {"method": "interval", "overrides": {"interval_steps": 5}}
    seeds = {v: sorted(e["seed"] for m in eps for e in m) for v, eps in report["episodes"].items()}
    assert seeds["plain"] == seeds["often"] == [300_000, 300_001, 300_002]  # matched start states
    res = report["results"]
    assert res["often"]["recoveries"] > res["plain"]["recoveries"]  # the override reached the policy
    pair = res["often"]["vs_plain"]
    assert len(pair["only_a"]) + len(pair["only_b"]) + pair["both"] + pair["neither"] == 3
    assert "| often |" in proc.stdout
    assert report["variants"]["often_v"]["overrides"] == {"interval_steps": 5, "value_policy_path": str(value)}
    assert report["episodes"]["often_v"] == report["episodes"]["often"]  # the named head ran, and it is the same head
    bad = [*cmd[:-1], f"often_v=interval:value_policy_path={tmp_path / 'nowhere'}"]
    proc = subprocess.run(bad, capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode != 0 and "is not a directory" in proc.stderr


def _run(tmp_path, name, env, successes, seeds=(7, 8, 9, 10), recoveries=None):
    recoveries = recoveries or [1] * len(seeds)
    eps = [[{"seed": s, "success": ok, "recoveries": r} for s, ok, r in zip(seeds, successes, recoveries, strict=True)]]
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({"env": env, "preset": "quick", "model_seeds": [0], "episodes": {name: eps}}))
    return f"{path}:{name}"


def test_variants_of_separate_runs_pair_by_start_state(tmp_path):
    """benchmarks/pair_results.py: a variant measured later pairs with an earlier run's by start state."""
    pair_table = load_script("pair_results").pair_table
    ref = _run(tmp_path, "aware", "bgr_caddy/test", [True, False, False, True])
    new = _run(tmp_path, "aware_local", "bgr_caddy/test", [True, True, True, False])
    rows, table = pair_table(ref, [new])
    assert [r["variant"] for r in rows] == ["aware", "aware_local"] and rows[1]["success"] == 0.75
    pr = rows[1]["vs_ref"]
    assert pr["only_a"] == [[0, 8], [0, 9]] and pr["only_b"] == [[0, 10]] and pr["sign_test_p"] == 1.0
    assert "| aware_local | 0.750 | 2 | 1 | 1.000 | 1.00 | 0 / 4 | 3 / 4 | 0 (0 / 0, 1.000) |" in table
    with pytest.raises(ValueError, match="not run on the same models and start states"):
        pair_table(ref, [_run(tmp_path, "other_seeds", "bgr_caddy/test", [True] * 4, seeds=(1, 2, 3, 4))])
    with pytest.raises(ValueError, match="is on bgr_caddy/train"):
        pair_table(ref, [_run(tmp_path, "train", "bgr_caddy/train", [True] * 4)])
    with pytest.raises(ValueError, match="has no variant 'nope'"):
        pair_table(ref.rpartition(":")[0] + ":nope", [new])


def test_the_pairing_plot_draws_each_variants_success_and_its_paired_counts(tmp_path):
    """``--plot``: one bar per variant at its success, Wilson interval as error bar, the pairing as its label."""
    mod = load_script("pair_results")
    ref = _run(tmp_path, "paper", "bgr_caddy/test", [True, False, False, True])
    new = _run(tmp_path, "fc4", "bgr_caddy/test", [True, True, True, False])
    rows, _ = mod.pair_table(ref, [new])
    fig = mod.plot_pairs(rows, tmp_path / "plots" / "pairs.png")
    assert (tmp_path / "plots" / "pairs.png").stat().st_size > 0
    ax = fig.axes[0]
    widths = sorted((bar.get_y(), bar.get_width()) for bar in ax.patches)  # bottom bar first: the last row
    assert [w for _, w in widths] == [0.75, 0.5]
    assert [t.get_text() for t in ax.texts] == ["reference", "2 / 1, p = 1"]
    ticks = dict(zip(ax.get_yticks(), (t.get_text() for t in ax.get_yticklabels()), strict=True))
    assert [ticks[y] for y in sorted(ticks, reverse=True)] == ["paper", "fc4"]  # the reference on top


def test_early_first_triggers_count_cuts_before_the_env_flags_a_failure(tmp_path):
    """A first trigger before the env's first flagged failure (or with none flagged) counts; one after does not."""
    mod = load_script("pair_results")
    assert not mod.early_first_trigger({"trigger_steps": [], "first_failure_step": None})
    assert mod.early_first_trigger({"trigger_steps": [30, 90], "first_failure_step": None})
    assert mod.early_first_trigger({"trigger_steps": [30], "first_failure_step": 31})
    assert not mod.early_first_trigger({"trigger_steps": [31], "first_failure_step": 30})
    ref, new = tmp_path / "paper.json", tmp_path / "cal.json"
    for path, name, early in ((ref, "paper", [1, 1, 1, 0]), (new, "cal", [0, 0, 1, 1])):
        eps = [
            {"seed": s, "success": False, "recoveries": 1, "trigger_steps": [20], "first_failure_step": 50 if e else 10}
            for s, e in zip((7, 8, 9, 10), early, strict=True)
        ]
        path.write_text(
            json.dumps({"env": "bgr_caddy/test", "preset": "quick", "model_seeds": [0], "episodes": {name: [eps]}})
        )
    rows, table = mod.pair_table(f"{ref}:paper", [f"{new}:cal"])
    assert rows[0]["early_first_triggers"] == 3 and rows[1]["early_first_triggers"] == 2
    assert rows[1]["early_first_triggers_vs_ref"] == {"only_a": 1, "only_b": 2, "sign_test_p": 1.0}
    assert table.splitlines()[-1].endswith("| 2 (1 / 2, 1.000) |")


def test_runs_on_disjoint_start_states_join_into_one_variant(tmp_path):
    """``a.json+b.json:name``: two 2-state runs of a variant pair with a 4-state run as one."""
    pair_table = load_script("pair_results").pair_table
    ref = _run(tmp_path, "base", "bgr_caddy/test", [True, False, False, True])
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    first = _run(tmp_path / "a", "bgr", "bgr_caddy/test", [False, True], seeds=(7, 8), recoveries=[0, 0])
    second = _run(tmp_path / "b", "bgr", "bgr_caddy/test", [True, True], seeds=(9, 10), recoveries=[2, 0])
    joined = first.rpartition(":")[0] + "+" + second
    rows, _ = pair_table(ref, [joined])
    assert rows[1]["episodes"] == 4 and rows[1]["success"] == 0.75
    assert rows[1]["first_attempt_successes"] == 2  # seeds 8 and 10: solved with no recovery
    assert rows[1]["successes_after_a_recovery"] == 1 and rows[1]["recoveries_total"] == 2  # seed 9
    assert rows[1]["vs_ref"]["only_a"] == [[0, 8], [0, 9]] and rows[1]["vs_ref"]["only_b"] == [[0, 7]]
    with pytest.raises(ValueError, match=r"start states \[7, 8\] are already in an earlier part"):
        pair_table(ref, [first.rpartition(":")[0] + "+" + first])
    other = _run(tmp_path, "bgr", "bgr_caddy/train", [True, True], seeds=(9, 10))
    with pytest.raises(ValueError, match="differs from the first part"):
        pair_table(ref, [first.rpartition(":")[0] + "+" + other])
