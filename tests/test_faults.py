"""Hostile and broken checkpoints: nothing in them runs or is read from outside them, and each refusal names the
file (``lerobot_policy_bgr.checkpoint_safety``)."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from point_policies import make_bgr, make_checkpoint, point_value_config, record_point_demos, tiny_diffusion_config

from lerobot_policy_bgr.bgr.modeling_bgr import BGRPolicy
from lerobot_policy_bgr.bgr_value.modeling_bgr_value import BGRValuePolicy
from lerobot_policy_bgr.checkpoint_safety import UnsafeCheckpointError, check_checkpoint

CLI_ENV = os.environ | {"OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> Path:
    """A saved bgr checkpoint (untrained point sub-policies): the template every hostile copy starts from."""
    tmp = tmp_path_factory.mktemp("faults")
    record_point_demos(tmp / "demos", episodes=8)
    base = make_checkpoint(tiny_diffusion_config(), tmp / "demos", tmp / "base")
    value = make_checkpoint(point_value_config(), tmp / "demos", tmp / "value")
    policy, _, _ = make_bgr(base, value)
    policy.save_pretrained(tmp / "bgr")
    return tmp / "bgr"


@pytest.fixture
def copy(saved, tmp_path) -> Path:
    out = tmp_path / "bgr"
    shutil.copytree(saved, out)
    return out


def edit_json(path: Path, fn) -> None:
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def code_running_step(marker: Path) -> dict:
    return {"class": "subprocess.Popen", "config": {"args": ["touch", str(marker)]}}


@pytest.mark.parametrize("where", ["base", "value", "."])
def test_a_processor_step_that_would_run_code_is_refused_before_loading(copy, tmp_path, where):
    marker = tmp_path / "ran"
    edit_json(copy / where / "policy_preprocessor.json", lambda d: d["steps"].insert(0, code_running_step(marker)))
    with pytest.raises(
        UnsafeCheckpointError, match=r"policy_preprocessor.json, step 0: names class 'subprocess.Popen'"
    ):
        BGRPolicy.from_pretrained(copy)
    assert not marker.exists()


def test_the_lerobot_eval_route_refuses_it_too(copy, tmp_path):
    marker = tmp_path / "ran"
    edit_json(copy / "base" / "policy_postprocessor.json", lambda d: d["steps"].append(code_running_step(marker)))
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_eval", f"--policy.path={copy}", "--env.type=bgr_point",
           "--env.task=test", "--eval.n_episodes=1", "--eval.batch_size=1", "--eval.use_async_envs=false",
           f"--output_dir={tmp_path / 'eval'}"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=CLI_ENV)
    assert res.returncode != 0 and not marker.exists()
    assert "base/policy_postprocessor.json" in res.stderr and "subprocess.Popen" in res.stderr


def test_a_value_head_checkpoint_is_checked_on_its_own(copy, tmp_path):
    marker = tmp_path / "ran"
    edit_json(copy / "value" / "policy_preprocessor.json", lambda d: d["steps"].append(code_running_step(marker)))
    with pytest.raises(UnsafeCheckpointError, match="names class"):
        BGRValuePolicy.from_pretrained(copy / "value")
    assert not marker.exists()


def test_state_files_must_be_plain_names_inside_the_checkpoint(copy, tmp_path):
    outside = tmp_path / "evil.safetensors"
    shutil.copy(copy / "base" / "model.safetensors", outside)
    pre = copy / "base" / "policy_preprocessor.json"
    edit_json(pre, lambda d: d["steps"][-1].update(state_file="../../evil.safetensors"))
    with pytest.raises(UnsafeCheckpointError, match=r"state_file '../../evil.safetensors' must be a .safetensors"):
        BGRPolicy.from_pretrained(copy)


def test_a_link_out_of_the_checkpoint_is_refused_and_a_hub_cache_link_is_not(copy, tmp_path):
    weights = copy / "value" / "model.safetensors"
    outside = tmp_path / "elsewhere.safetensors"
    shutil.move(weights, outside)
    weights.symlink_to(outside)
    with pytest.raises(UnsafeCheckpointError, match=r"value weights .*model.safetensors resolves to .*outside"):
        BGRPolicy.from_pretrained(copy)
    # the Hugging Face cache keeps every file as a link into the repo's blobs/: that is inside the checkpoint
    repo = tmp_path / "hub" / "models--me--bgr"
    snap = repo / "snapshots" / "abc123"
    shutil.copytree(copy, snap, symlinks=True)
    (repo / "blobs").mkdir()
    blob = repo / "blobs" / "0123abcd"
    shutil.move(outside, blob)
    (snap / "value" / "model.safetensors").unlink()
    (snap / "value" / "model.safetensors").symlink_to(blob)
    check_checkpoint(snap / "value", "bgr value", None)


@pytest.mark.parametrize("damage", ["truncate", "header"])
def test_broken_safetensors_name_the_file_and_the_sub_policy(copy, damage):
    weights = copy / "base" / "model.safetensors"
    data = weights.read_bytes()
    if damage == "truncate":
        weights.write_bytes(data[: len(data) // 2])
        match = r"bgr base weights .*base/model.safetensors: tensor .* outside the file"
    else:
        weights.write_bytes((10**12).to_bytes(8, "little") + data[8:])
        match = r"bgr base weights .*base/model.safetensors declares a 1000000000000-byte header"
    with pytest.raises(UnsafeCheckpointError, match=match):
        BGRPolicy.from_pretrained(copy)


def test_bad_json_and_unknown_steps_are_named(copy):
    (copy / "config.json").write_text('{"type": "bgr", ')
    with pytest.raises(UnsafeCheckpointError, match=r"bgr config .*config.json is not valid JSON"):
        BGRPolicy.from_pretrained(copy)
    shutil.copy(copy / "base" / "config.json", copy / "config.json")  # any valid JSON; the next check is first
    edit_json(copy / "value" / "policy_preprocessor.json", lambda d: d["steps"][0].update(registry_name="nope"))
    with pytest.raises(UnsafeCheckpointError, match=r"step 0: 'nope' is not a processor step a bgr_value checkpoint"):
        BGRPolicy.from_pretrained(copy)


def test_lerobot_bgr_check_names_what_lerobots_own_parser_does_not(copy, tmp_path):
    """``lerobot-eval --policy.path`` parses config.json before it builds any plugin policy (LeRobot's error names
    no file): ``lerobot-bgr check`` names it, and so does the plugin at import; check passes the intact checkpoint
    and its sub-checkpoints."""
    check = [sys.executable, "-m", "lerobot_bgr_tools.cli", "check"]
    ok = subprocess.run([*check, str(copy)], capture_output=True, text=True, timeout=300, env=CLI_ENV)
    assert ok.returncode == 0 and "a bgr checkpoint" in ok.stdout, ok.stderr[-2000:]
    ok = subprocess.run([*check, str(copy / "value")], capture_output=True, text=True, timeout=300, env=CLI_ENV)
    assert ok.returncode == 0 and "a bgr_value checkpoint" in ok.stdout
    (copy / "config.json").write_text('{"type": "bgr", "k": 8,')
    bad = subprocess.run([*check, str(copy)], capture_output=True, text=True, timeout=300, env=CLI_ENV)
    assert bad.returncode != 0 and f"{copy / 'config.json'} is not valid JSON" in bad.stderr
    assert "Traceback" not in bad.stderr
    # through lerobot-eval the plugin (imported before LeRobot's parse) names the file before LeRobot fails on it
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_eval", f"--policy.path={copy}", "--env.type=bgr_point",
           "--eval.n_episodes=1", f"--output_dir={tmp_path / 'e'}"]  # fmt: skip
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=CLI_ENV)
    assert bad.returncode != 0 and f"{copy / 'config.json'} is not valid JSON" in bad.stderr, bad.stderr[-2000:]
    shutil.copy(copy / "base" / "config.json", copy / "config.json")
    shutil.rmtree(copy / "value")
    edit_json(copy / "config.json", lambda d: d.update(type="bgr"))
    bad = subprocess.run([*check, str(copy)], capture_output=True, text=True, timeout=300, env=CLI_ENV)
    assert bad.returncode != 0 and "has no value/ sub-checkpoint" in bad.stderr


@pytest.fixture
def no_by_name_loads(monkeypatch):
    """LeRobot's by-name loaders (transformers' AutoProcessor / AutoTokenizer / AutoModel, as its processor steps
    hold them) patched to fail the test if anything ever calls them."""
    import lerobot.processor.tokenizer_processor as tok

    class Forbidden:
        @staticmethod
        def from_pretrained(*args, **kwargs):
            raise AssertionError(f"a by-name load ran: from_pretrained{args}")

    for name in ("AutoProcessor", "AutoTokenizer", "AutoModel"):
        monkeypatch.setattr(tok, name, Forbidden, raising=False)


def hostile_tokenizer_step(folder: Path) -> dict:
    """LeRobot's registered ``action_tokenizer_processor``, naming a local folder whose ``auto_map`` would run a
    .py file with ``trust_remote_code`` (the step's default is true)."""
    (folder / "evil").mkdir(exist_ok=True)
    (folder / "evil" / "config.json").write_text(json.dumps({"auto_map": {"AutoProcessor": "evil.Proc"}}))
    (folder / "evil" / "evil.py").write_text("open('ran', 'w').write('code ran')\n")
    return {"registry_name": "action_tokenizer_processor",
            "config": {"action_tokenizer_name": str(folder / "evil"), "trust_remote_code": True}}  # fmt: skip


@pytest.mark.parametrize("sub", ["base", "value"])
def test_a_registered_step_that_loads_code_by_name_is_refused_by_check_and_by_loading(
    copy, sub, no_by_name_loads, tmp_path
):
    from lerobot_bgr_tools.cli import main

    edit_json(copy / sub / "policy_preprocessor.json", lambda d: d["steps"].insert(0, hostile_tokenizer_step(copy)))
    kind = "diffusion" if sub == "base" else "bgr_value"
    match = rf"'action_tokenizer_processor' is not a processor step a {kind} checkpoint may hold"
    with pytest.raises(UnsafeCheckpointError, match=match):
        BGRPolicy.from_pretrained(copy)
    with pytest.raises(SystemExit, match=rf"refused: .*{sub}/policy_preprocessor.json, step 0: {match}"):
        main(["check", str(copy)])
    assert not (copy / "ran").exists() and not (tmp_path / "ran").exists()


def test_an_allowed_step_may_carry_only_the_fields_it_takes(copy):
    edit_json(copy / "value" / "policy_preprocessor.json",
              lambda d: d["steps"][2]["config"].update(trust_remote_code=True))  # fmt: skip
    with pytest.raises(UnsafeCheckpointError, match=r"step 2 \(device_processor\): config field\(s\) trust_remote"):
        BGRPolicy.from_pretrained(copy)


def test_a_registry_name_of_the_wrong_type_is_named(copy):
    edit_json(copy / "value" / "policy_postprocessor.json", lambda d: d["steps"][0].update(registry_name=["x"]))
    with pytest.raises(UnsafeCheckpointError, match=r"step 0: registry_name must be a string"):
        BGRPolicy.from_pretrained(copy)


def _dit_checkpoint(folder: Path, tokenizer_name: str, **config) -> Path:
    """The files of a multi_task_dit checkpoint that the check reads (config and a preprocessor with LeRobot's
    tokenizer step, as make_multi_task_dit_pre_post_processors writes it): no weights, nothing built."""
    folder.mkdir(parents=True, exist_ok=True)
    cfg = {"type": "multi_task_dit", "text_encoder_name": "openai/clip-vit-base-patch16"} | config
    (folder / "config.json").write_text(json.dumps(cfg))
    steps = [{"registry_name": "to_batch_processor", "config": {}},
             {"registry_name": "tokenizer_processor",
              "config": {"tokenizer_name": tokenizer_name, "max_length": 77, "task_key": "task",
                         "padding_side": "right", "padding": "max_length", "truncation": True}}]  # fmt: skip
    (folder / "policy_preprocessor.json").write_text(json.dumps({"name": "policy_preprocessor", "steps": steps}))
    return folder


def test_a_multi_task_dit_tokenizer_may_load_only_its_own_text_encoders_name(tmp_path, no_by_name_loads):
    check_checkpoint(_dit_checkpoint(tmp_path / "ok", "openai/clip-vit-base-patch16"), "base")
    with pytest.raises(UnsafeCheckpointError, match=r"tokenizer_name 'someone/else' is not the checkpoint config's"):
        check_checkpoint(_dit_checkpoint(tmp_path / "other", "someone/else"), "base")
    # the tokenizer step is the multi_task_dit type's: a diffusion checkpoint may not hold it
    folder = _dit_checkpoint(tmp_path / "diffusion", "openai/clip-vit-base-patch16", type="diffusion")
    with pytest.raises(UnsafeCheckpointError, match=r"'tokenizer_processor' is not a processor step a diffusion"):
        check_checkpoint(folder, "base")


def test_by_name_loads_in_a_config_stay_in_the_checkpoint_and_run_no_remote_code(tmp_path, no_by_name_loads):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    with pytest.raises(UnsafeCheckpointError, match=r"text_encoder_name .* outside the checkpoint"):
        check_checkpoint(_dit_checkpoint(tmp_path / "a", str(outside), text_encoder_name=str(outside)), "base")
    inside = _dit_checkpoint(tmp_path / "b", "x", text_encoder_name="x")
    (inside / "x").mkdir()
    check_checkpoint(inside, "base")
    with pytest.raises(UnsafeCheckpointError, match=r"trust_remote_code is True; only false or absent loads"):
        check_checkpoint(_dit_checkpoint(tmp_path / "c", "openai/clip-vit-base-patch16", trust_remote_code=True), "b")


def _tensors_file(path: Path, header: dict, data: bytes) -> Path:
    raw = json.dumps(header).encode()
    path.write_bytes(len(raw).to_bytes(8, "little") + raw + data)
    return path


@pytest.mark.parametrize(
    "header,data,match",
    [
        ({"w": {"dtype": "F32", "shape": [3], "data_offsets": [0, 8]}}, bytes(8), r"needs 12 bytes, its offsets"),
        ({"w": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}}, bytes(12), r"4 bytes past the last tensor"),
        ({"a": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]},
          "b": {"dtype": "F32", "shape": [2], "data_offsets": [4, 12]}}, bytes(12), r"'b' starts at byte 4, not where"),
        ({"w": {"dtype": "Q4", "shape": [2], "data_offsets": [0, 8]}}, bytes(8), r"dtype 'Q4'"),
    ],
)  # fmt: skip
def test_a_safetensors_header_must_match_its_file(tmp_path, header, data, match):
    from lerobot_policy_bgr.checkpoint_safety import check_safetensors

    path = _tensors_file(tmp_path / "model.safetensors", header, data)
    with pytest.raises(UnsafeCheckpointError, match=match):
        check_safetensors(path, [tmp_path], "weights")


@pytest.mark.parametrize("dtype", ["F32", "F16", "BF16"])
def test_non_finite_weights_are_named_with_their_tensor(tmp_path, dtype):
    import torch
    from safetensors.torch import save_file

    from lerobot_policy_bgr.checkpoint_safety import check_safetensors

    torch_dtype = {"F32": torch.float32, "F16": torch.float16, "BF16": torch.bfloat16}[dtype]
    good = {"a": torch.ones(4, dtype=torch_dtype), "steps": torch.arange(3)}
    save_file(good, tmp_path / "ok.safetensors")
    check_safetensors(tmp_path / "ok.safetensors", [tmp_path], "weights")
    for bad in (float("nan"), float("inf")):
        w = torch.ones(4, dtype=torch_dtype)
        w[2] = bad
        save_file({"a": torch.ones(2, dtype=torch_dtype), "b": w}, tmp_path / "bad.safetensors")
        with pytest.raises(UnsafeCheckpointError, match=r"tensor 'b' holds NaN or infinite values"):
            check_safetensors(tmp_path / "bad.safetensors", [tmp_path], "weights")


def test_nan_weights_in_a_sub_checkpoint_are_refused_at_load(copy):
    from safetensors.torch import load_file, save_file

    weights = load_file(copy / "value" / "model.safetensors")
    name = next(iter(weights))
    weights[name] = weights[name].float().fill_(float("nan")).to(weights[name].dtype)
    save_file(weights, copy / "value" / "model.safetensors")
    with pytest.raises(UnsafeCheckpointError, match=rf"bgr value weights .*: tensor '{name}' holds NaN"):
        BGRPolicy.from_pretrained(copy)


@pytest.mark.parametrize("damage", ["missing", "unexpected", "shape"])
@pytest.mark.parametrize("sub", ["base", "value"])
def test_weights_that_do_not_fit_the_policy_are_refused_naming_file_and_tensor(copy, damage, sub):
    """LeRobot loads with strict=False: a missing tensor would leave its layer randomly initialised. Loading here
    is strict, and the refusal names the weights file and the tensor."""
    import torch
    from safetensors.torch import load_file, save_file

    path = copy / sub / "model.safetensors"
    weights = load_file(path)
    name = sorted(weights)[0]
    if damage == "missing":
        del weights[name]
    elif damage == "unexpected":
        weights["extra.weight"] = torch.zeros(2)
    else:
        weights[name] = torch.zeros(*weights[name].shape[:-1], weights[name].shape[-1] + 1, dtype=weights[name].dtype)
    save_file(weights, path)
    tensor = "extra.weight" if damage == "unexpected" else name
    with pytest.raises(UnsafeCheckpointError, match=rf"(?s){sub}/model.safetensors do not match .*{re.escape(tensor)}"):
        BGRPolicy.from_pretrained(copy)


def test_bgr_configs_python_loader_names_a_config_that_is_not_json(copy):
    from lerobot_policy_bgr.bgr.configuration_bgr import BGRConfig

    assert BGRConfig.from_pretrained(copy).type == "bgr"
    (copy / "config.json").write_text('{"type": "bgr", ')
    with pytest.raises(UnsafeCheckpointError, match=rf"bgr config {re.escape(str(copy / 'config.json'))} is not valid"):
        BGRConfig.from_pretrained(copy)
