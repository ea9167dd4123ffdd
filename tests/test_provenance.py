"""What a results file records about where it came from."""

import subprocess

import pytest

from lerobot_bgr_tools.provenance import config_hash, git_commit, provenance


def test_provenance_records_commit_versions_settings_and_the_blocks_purpose(tmp_path):
    rec = provenance("strong", {"demos": 500, "episodes": 64}, 500_000, 64, "held-out", common_noise=True)
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert rec["commit"] == head and isinstance(rec["dirty"], bool)
    assert set(rec["versions"]) == {"lerobot", "torch", "robosuite", "mujoco", "lerobot_policy_bgr"}
    assert rec["versions"]["lerobot"] == "0.6.1"
    assert rec["start_states"] == {"first": 500_000, "count": 64, "purpose": "held-out"}
    assert rec["preset"] == "strong" and rec["common_noise"] is True
    with pytest.raises(ValueError, match="purpose must be one of"):
        provenance("strong", {}, 0, 1, "tuning")
    assert git_commit(tmp_path) == {"commit": None, "dirty": None}  # not a checkout


def test_the_config_hash_tells_settings_apart_and_ignores_their_order():
    assert config_hash({"a": 1, "b": (2, 3)}) == config_hash({"b": (2, 3), "a": 1})
    assert config_hash({"a": 1}) != config_hash({"a": 2})
