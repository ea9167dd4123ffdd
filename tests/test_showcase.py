"""``lerobot-bgr showcase`` (README command 1's real-task part) on the committed checkpoints, shortened."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_showcase_compares_the_methods_on_matched_start_states_with_a_figure(tmp_path):
    out = tmp_path / "showcase"
    cmd = [sys.executable, "-m", "lerobot_bgr_tools.cli", "showcase", "--episodes", "2", "--horizon", "40",
           "--workers", "2", "--out", str(out)]  # fmt: skip
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900,
                         env=os.environ | {"OMP_NUM_THREADS": "1"})  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    report = json.loads((out / "results.json").read_text())
    assert report["seeds"] == [900000, 900001] and report["common_noise"] and report["env"] == "bgr_caddy/test"
    assert list(report["results"]) == ["base", "bgr_no_skew", "bgr"]
    for method, pair in report["pairs"].items():  # the paired counts are the episodes' own
        solved = {e["seed"] for e in report["episodes"][method][0] if e["success"]}
        base = {e["seed"] for e in report["episodes"]["base"][0] if e["success"]}
        assert {s for _, s in pair["only_a"]} == solved - base and {s for _, s in pair["only_b"]} == base - solved
    assert all(e["steps"] <= 40 for eps in report["episodes"].values() for e in eps[0])
    assert (out / "showcase.png").stat().st_size > 10_000
    assert "| bgr_no_skew |" in res.stdout and "2 start states are a demonstration, not a result" in res.stdout


def test_showcase_uses_the_calibration_committed_beside_its_checkpoints(tmp_path):
    """The default bench's benchmark calibration is found beside its checkpoints; `paper` and a named file win."""
    from lerobot_bgr_tools.showcase import calibration_path

    strong = REPO / "benchmarks" / "checkpoints" / "strong"
    found = calibration_path(strong, "bgr_caddy", 0, None)
    assert found == strong / "models" / "bgr_caddy" / "seed0" / "calibration.json"
    assert json.loads(found.read_text())["progress_ratio"] == pytest.approx(0.8108, abs=1e-4)  # the benchmark's
    assert calibration_path(strong, "bgr_caddy", 0, "paper") is None
    assert calibration_path(tmp_path, "bgr_caddy", 0, None) is None  # nothing beside: the paper's ratio 1
    with pytest.raises(SystemExit, match="no such file"):
        calibration_path(strong, "bgr_caddy", 0, str(tmp_path / "nowhere.json"))
