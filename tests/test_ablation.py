"""benchmarks/ablation.py: variants of a method on one benchmark's models and matched start states, each paired
with the first."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_ablation():
    spec = importlib.util.spec_from_file_location("ablation", ROOT / "benchmarks" / "ablation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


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


@pytest.mark.slow
def test_variants_run_on_the_same_start_states_with_their_overrides(tmp_path):
    from lerobot_policy_bgr.benchmark_presets import PRESETS
    from lerobot_policy_bgr.benchmark_training import collect_demos, train_models

    bench = tmp_path / "bench"  # a benchmark's models/ layout, without its evaluation
    train_models(PRESETS["smoke"], "bgr_point", collect_demos(PRESETS["smoke"], "bgr_point", bench / "data"), bench)
    out = tmp_path / "ablation.json"
    from lerobot_policy_bgr.benchmark_training import trained_checkpoints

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
