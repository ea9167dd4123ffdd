"""Hub ids pulled for real: a dataset pushed by ``lerobot-bgr collect --push-to-hub`` and a bgr checkpoint pushed by
``lerobot-bgr bundle --push-to-hub`` are served by a local olah and used by ``owner/name`` through LeRobot's own CLIs.

The pushes go through LeRobot's and huggingface_hub's code down to ``create_commit``, which records the files
(``offline_hub.PushRecorder``); exactly those files are what olah serves. What the real hub does with an upload
(auth, LFS, its own checks) cannot be tested offline.
"""

import json
import os
import socket
import subprocess
import sys

import pytest
import torch
from offline_hub import OfflineHub, PushRecorder
from point_policies import make_checkpoint, point_value_config, tiny_diffusion_config

DATASET, MODEL = "bgr-tests/point_demos", "bgr-tests/point_bgr"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_pushed_dataset_and_bgr_checkpoint_pull_back_by_hub_id(tmp_path, monkeypatch):
    from lerobot_bgr_tools.cli import main

    torch.set_num_threads(1)
    recorder = PushRecorder(tmp_path / "staging", monkeypatch)
    root = tmp_path / "demos"
    assert main(["collect", "--env", "bgr_point", "--episodes", "6", "--root", str(root),
                 "--repo-id", DATASET, "--push-to-hub"]) == 0  # fmt: skip
    pushed = recorder.files("dataset", DATASET)
    assert "meta/info.json" in pushed and "README.md" in pushed
    assert any(p.startswith("data/") and p.endswith(".parquet") for p in pushed)
    assert recorder.tags[("dataset", DATASET)] == {"v3.0"}  # what LeRobot 0.6.1 resolves the revision by

    base = make_checkpoint(tiny_diffusion_config(), root, tmp_path / "base", steps=20, repo=DATASET)
    value = make_checkpoint(point_value_config(), root, tmp_path / "value", steps=20, repo=DATASET)
    assert main(["bundle", "--base", str(base), "--value", str(value), "--out", str(tmp_path / "bundle"),
                 "--set", "k=8", "--push-to-hub", MODEL]) == 0  # fmt: skip
    local = sorted(str(p.relative_to(tmp_path / "bundle")) for p in (tmp_path / "bundle").rglob("*") if p.is_file())
    model_files = recorder.files("model", MODEL)
    assert {"base/config.json", "value/config.json", "config.json"} <= set(model_files)
    assert set(local) <= set(model_files)  # everything --out holds is what was pushed (plus the model card)

    hub = OfflineHub(tmp_path / "hub", _free_port())
    hub.publish("dataset", DATASET, recorder.folder("dataset", DATASET), tags=recorder.tags[("dataset", DATASET)])
    hub.publish("model", MODEL, recorder.folder("model", MODEL))
    hub.start()
    try:
        env = os.environ | {
            "HF_ENDPOINT": hub.endpoint,
            "HF_HOME": str(tmp_path / "hf_home"),
            "HF_LEROBOT_HOME": str(tmp_path / "lerobot_home"),
            "OMP_NUM_THREADS": "1",
        }
        env.pop("HF_HUB_OFFLINE", None)

        def cli(*cmd, timeout=600):
            res = subprocess.run(list(cmd), capture_output=True, text=True, timeout=timeout, env=env)
            assert res.returncode == 0, res.stderr[-4000:]
            return res

        res = cli(sys.executable, "-m", "lerobot_bgr_tools.cli", "check", MODEL)
        assert "a bgr checkpoint" in res.stdout
        out = tmp_path / "eval"
        cli(sys.executable, "-m", "lerobot.scripts.lerobot_eval", f"--policy.path={MODEL}", "--env.type=bgr_point",
            "--env.task=test", "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.device=cpu",
            f"--output_dir={out}")  # fmt: skip
        assert json.loads((out / "eval_info.json").read_text())["overall"]["n_episodes"] == 1

        train = tmp_path / "train"
        cli(sys.executable, "-m", "lerobot.scripts.lerobot_train", f"--dataset.repo_id={DATASET}",
            "--policy.type=bgr_value", "--policy.value_inputs=state", "--policy.device=cpu",
            "--policy.push_to_hub=false", "--steps=2", "--batch_size=4", "--num_workers=0", "--save_freq=2",
            "--log_freq=1", f"--output_dir={train}")  # fmt: skip
        trained = train / "checkpoints" / "last" / "pretrained_model"
        assert json.loads((trained / "config.json").read_text())["type"] == "bgr_value"
        # the dataset really came from the server: the same episodes, in LeRobot's hub cache, not the local root
        (downloaded,) = (tmp_path / "lerobot_home").rglob("info.json")
        assert json.loads(downloaded.read_text())["total_episodes"] == 6
    finally:
        hub.stop()
