"""What loading a checkpoint may do: read JSON and safetensors files inside it, and build processor steps that
are registered by name. Checked before any weights or processors are loaded.

LeRobot's processor loader (``DataProcessorPipeline.from_pretrained``) resolves a step by its
``"registry_name"`` or else by ``"class"`` — a dotted import path that it imports and instantiates with the
saved ``config`` *before* checking that it is a processor step. A checkpoint made of JSON and safetensors
alone can therefore run code when it is loaded (``{"class": "subprocess.Popen", "config": {"args": [...]}}``).
:func:`check_checkpoint` refuses, for every checkpoint folder this plugin loads (the ``bgr`` checkpoint, its
``base/`` and ``value/`` sub-checkpoints, ``bgr_value`` checkpoints, and sub-policies given by path):

* a processor step that is not on the allow-list of the checkpoint's policy type (:data:`ALLOWED_STEPS`:
  LeRobot's default steps for every type, which load nothing; a step that loads a tokenizer by name only for the
  type that needs it, with that name equal to the config's own field, :data:`BY_NAME`), or that carries a config
  field the step does not take;
* a config that asks for remote code (``trust_remote_code`` true) or names a local path outside the checkpoint
  for something its policy type loads by name (:data:`CONFIG_BY_NAME`);
* a ``state_file`` that is not a plain ``.safetensors`` file name next to its JSON;
* a file that resolves outside the checkpoint (a symbolic link out of it) — except, for a Hugging Face cache
  snapshot, into that repository's own cache folder (the cache stores every file as a link into ``blobs/``);
* a safetensors file whose header is malformed, oversized or points past the end of the file (truncated), whose
  tensors' offsets do not match their shapes and dtypes or leave gaps, overlaps or bytes past the last tensor, or
  whose float tensors hold NaN or infinite values;
* a JSON file that does not parse.

Each refusal names the file, the step where there is one, and why. What it does not cover: a plain LeRobot
policy loaded by LeRobot itself (e.g. ``lerobot-eval --policy.path=<diffusion checkpoint>``) goes through
LeRobot's loader unchecked.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

PROCESSOR_FILES = ("policy_preprocessor.json", "policy_postprocessor.json")

# The processor steps a checkpoint may hold, per policy type, and the config fields each step may carry: an
# explicit allow-list, not "whatever is registered" (LeRobot registers steps that load files, tokenizers or
# models by a name taken from the checkpoint, e.g. ``action_tokenizer_processor`` with ``trust_remote_code``
# true by default, and which steps are registered depends on what was imported first). Every type gets
# LeRobot's default steps, which load nothing; a step that loads something by name is allowed only for the
# type that needs it, with that name tied to a field of the checkpoint's own config (BY_NAME).
_DEFAULT_STEPS: dict[str, frozenset[str]] = {
    "rename_observations_processor": frozenset({"rename_map"}),
    "to_batch_processor": frozenset(),
    "device_processor": frozenset({"device", "float_dtype"}),
    "normalizer_processor": frozenset({"eps", "features", "norm_map"}),
    "unnormalizer_processor": frozenset({"eps", "features", "norm_map"}),
}
ALLOWED_STEPS: dict[str, dict[str, frozenset[str]]] = {
    "diffusion": _DEFAULT_STEPS,
    "bgr_value": _DEFAULT_STEPS,
    "bgr": _DEFAULT_STEPS,
    # its preprocessor tokenises the task string with the text encoder's own tokenizer (LeRobot 0.6.1's
    # make_multi_task_dit_pre_post_processors); that tokenizer is loaded by name, without remote code
    "multi_task_dit": _DEFAULT_STEPS
    | {
        "tokenizer_processor": frozenset(
            {"tokenizer_name", "max_length", "task_key", "padding_side", "padding", "truncation"}
        )
    },
}
# (policy type, step, config field that names what the step loads) -> the checkpoint config's field it must equal
BY_NAME: dict[tuple[str, str, str], str] = {
    ("multi_task_dit", "tokenizer_processor", "tokenizer_name"): "text_encoder_name",
}
# config.json fields that name something a policy type loads by name (a local path must lie in the checkpoint)
CONFIG_BY_NAME: dict[str, tuple[str, ...]] = {
    "multi_task_dit": ("text_encoder_name", "vision_encoder_name"),
    "diffusion": ("pretrained_backbone_weights",),
}
MAX_HEADER_BYTES = 100 * 2**20  # safetensors' own reader refuses headers above 100 MB


def is_local(path: str) -> bool:
    """A hub id is ``owner/name``; anything else (or anything that exists on disk) is a local path."""
    p = Path(path)
    return p.exists() or p.is_absolute() or path.startswith(".") or path.count("/") != 1


def local_checkpoint(path: str, revision: str | None = None) -> str:
    """A local folder for a checkpoint: the path itself, or a hub id's snapshot of its JSON and safetensors
    files only (all a checkpoint needs; nothing that could be unpickled)."""
    if is_local(path):
        return path
    from huggingface_hub import snapshot_download

    return snapshot_download(path, revision=revision, allow_patterns=["*.json", "*.safetensors"])


class UnsafeCheckpointError(ValueError):
    """A checkpoint file that loading would have to trust: refused before anything is loaded."""


def allowed_roots(directory: Path) -> list[Path]:
    """Where files of a checkpoint may resolve to: the folder itself, and for a Hugging Face cache snapshot
    (``.../models--owner--name/snapshots/<rev>/``) that repository's cache folder."""
    root = Path(directory).resolve()
    roots = [root]
    plain = Path(directory).absolute()
    for p in (plain, *plain.parents):
        if p.parent.name == "snapshots" and p.parent.parent.name.startswith(("models--", "datasets--")):
            roots.append(p.parent.parent.resolve())
            break
    return roots


def _inside(path: Path, roots: list[Path], what: str) -> Path:
    real = path.resolve()
    if not any(real == r or real.is_relative_to(r) for r in roots):
        raise UnsafeCheckpointError(f"{what} {path} resolves to {real}, outside the checkpoint; refused")
    return real


def _load_json(path: Path, what: str) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UnsafeCheckpointError(f"{what} {path} is not valid JSON: {e}") from e
    if not isinstance(data, dict):
        raise UnsafeCheckpointError(f"{what} {path} must hold a JSON object, found {type(data).__name__}")
    return data


def read_json_config(path: Path, what: str) -> dict:
    """A checkpoint's JSON object at ``path``, or an :class:`UnsafeCheckpointError` naming the file."""
    return _load_json(path, what)


def check_safetensors(path: Path, roots: list[Path], what: str) -> None:
    """The header of a safetensors file is well formed and every tensor lies inside the file."""
    if not path.is_file():
        raise UnsafeCheckpointError(f"{what} {path} is missing")
    real = _inside(path, roots, what)
    size = real.stat().st_size
    with open(real, "rb") as f:
        head = f.read(8)
        if len(head) < 8:
            raise UnsafeCheckpointError(f"{what} {path} is truncated ({size} bytes): not a safetensors file")
        (n,) = struct.unpack("<Q", head)
        if n > MAX_HEADER_BYTES or n > size - 8:
            raise UnsafeCheckpointError(
                f"{what} {path} declares a {n}-byte header in a {size}-byte file: truncated or not safetensors"
            )
        raw = f.read(n)
    try:
        header = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UnsafeCheckpointError(f"{what} {path} has a malformed safetensors header: {e}") from e
    data_bytes = size - 8 - n
    spans = []
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        offsets = entry.get("data_offsets") if isinstance(entry, dict) else None
        if not (isinstance(offsets, list) and len(offsets) == 2 and 0 <= offsets[0] <= offsets[1] <= data_bytes):
            raise UnsafeCheckpointError(
                f"{what} {path}: tensor {name!r} lies outside the file's {data_bytes} data bytes (truncated?)"
            )
        dtype, shape = entry.get("dtype"), entry.get("shape")
        if dtype not in DTYPE_BYTES or not (isinstance(shape, list) and all(isinstance(d, int) and d >= 0
                                                                            for d in shape)):  # fmt: skip
            raise UnsafeCheckpointError(f"{what} {path}: tensor {name!r} has dtype {dtype!r} / shape {shape!r}")
        expected = DTYPE_BYTES[dtype] * math.prod(shape)
        if offsets[1] - offsets[0] != expected:
            raise UnsafeCheckpointError(
                f"{what} {path}: tensor {name!r} ({dtype} {shape}) needs {expected} bytes, its offsets hold "
                f"{offsets[1] - offsets[0]}"
            )
        spans.append((offsets[0], offsets[1], name, dtype))
    spans.sort()
    end = 0
    for start, stop, name, _ in spans:
        if start != end:
            raise UnsafeCheckpointError(
                f"{what} {path}: tensor {name!r} starts at byte {start}, not where the one before ended ({end}): "
                f"overlapping or a gap"
            )
        end = stop
    if end != data_bytes:
        raise UnsafeCheckpointError(f"{what} {path}: {data_bytes - end} bytes past the last tensor's data")
    _check_finite(real, 8 + n, spans, f"{what} {path}")


# safetensors dtypes and their sizes in bytes
DTYPE_BYTES = {"BOOL": 1, "U8": 1, "I8": 1, "F8_E4M3": 1, "F8_E5M2": 1, "I16": 2, "U16": 2, "F16": 2, "BF16": 2,
               "I32": 4, "U32": 4, "F32": 4, "I64": 8, "U64": 8, "F64": 8}  # fmt: skip


def _check_finite(path: Path, data_start: int, spans: list, what: str) -> None:
    """Every float tensor holds finite numbers only (NaN or inf weights come from a training that diverged)."""
    import numpy as np

    floats = {"F16": np.float16, "F32": np.float32, "F64": np.float64}
    for start, stop, name, dtype in spans:
        if stop == start or dtype not in (*floats, "BF16"):
            continue
        raw = np.memmap(path, dtype=np.uint8, mode="r", offset=data_start + start, shape=(stop - start,))
        if dtype == "BF16":  # no numpy bfloat16: its exponent bits all set means inf or NaN
            bad = ((raw.view(np.uint16) & 0x7F80) == 0x7F80).any()
        else:
            bad = not np.isfinite(raw.view(floats[dtype])).all()
        if bad:
            raise UnsafeCheckpointError(f"{what}: tensor {name!r} holds NaN or infinite values")


def allowed_steps(policy_type: str | None) -> dict[str, frozenset[str]]:
    """The processor steps (name -> config fields) a checkpoint of ``policy_type`` may hold: LeRobot's default
    steps for any type, plus those :data:`ALLOWED_STEPS` gives the types that need more."""
    return ALLOWED_STEPS.get(policy_type or "", _DEFAULT_STEPS)


def check_processor_json(
    path: Path, roots: list[Path], what: str, policy_type: str | None = None, config: dict | None = None
) -> None:
    """Every step is one this policy type may hold (:func:`allowed_steps`), with only the config fields that step
    takes; a by-name field equals the checkpoint config's own field (:data:`BY_NAME`) and names nothing that
    would run remote code; its state file is a safetensors file next to the JSON."""
    _inside(path, roots, what)
    cfg = _load_json(path, what)
    steps = cfg.get("steps")
    if not isinstance(steps, list):
        raise UnsafeCheckpointError(f"{what} {path} has no list of 'steps'")
    allowed = allowed_steps(policy_type)
    kind = policy_type or "untyped"
    for i, step in enumerate(steps):
        if not isinstance(step, dict):
            raise UnsafeCheckpointError(f"{what} {path}, step {i}: not a JSON object")
        name = step.get("registry_name")
        if name is None:
            raise UnsafeCheckpointError(
                f"{what} {path}, step {i}: names class {step.get('class')!r} instead of a registered processor "
                f"step; loading it would import and call that class. Refused"
            )
        if not isinstance(name, str):
            raise UnsafeCheckpointError(f"{what} {path}, step {i}: registry_name must be a string, got {name!r}")
        if name not in allowed:
            raise UnsafeCheckpointError(
                f"{what} {path}, step {i}: {name!r} is not a processor step a {kind} checkpoint may hold "
                f"(allowed: {', '.join(sorted(allowed))}); refused before anything is loaded"
            )
        step_cfg = step.get("config", {})
        if not isinstance(step_cfg, dict):
            raise UnsafeCheckpointError(f"{what} {path}, step {i} ({name}): 'config' must be a JSON object")
        extra = sorted(set(step_cfg) - allowed[name])
        if extra:
            raise UnsafeCheckpointError(
                f"{what} {path}, step {i} ({name}): config field(s) {', '.join(extra)} are not ones this step "
                f"takes (allowed: {', '.join(sorted(allowed[name])) or 'none'}); refused"
            )
        for field_name, value in step_cfg.items():
            if (own := BY_NAME.get((kind, name, field_name))) is None:
                continue
            expected = (config or {}).get(own)
            if value != expected:
                raise UnsafeCheckpointError(
                    f"{what} {path}, step {i} ({name}): {field_name} {value!r} is not the checkpoint config's "
                    f"{own} ({expected!r}); a step may load only what its policy loads. Refused"
                )
        state = step.get("state_file")
        if state is not None:
            if not isinstance(state, str) or Path(state).name != state or not state.endswith(".safetensors"):
                raise UnsafeCheckpointError(
                    f"{what} {path}, step {i} ({name}): state_file {state!r} must be a .safetensors file name "
                    f"in the checkpoint folder"
                )
            check_safetensors(path.parent / state, roots, f"{what} state file of step {i} ({name})")


def check_config_names(config: dict, config_path: Path, roots: list[Path], what: str) -> None:
    """A config field that names something the policy type loads by name (:data:`CONFIG_BY_NAME`) may name a hub
    id, but a local path must lie inside the checkpoint; ``trust_remote_code`` may be absent or false only."""
    kind = config.get("type")
    for key, value in config.items():
        if "trust_remote_code" in key and value not in (None, False):
            raise UnsafeCheckpointError(f"{what} {config_path}: {key} is {value!r}; only false or absent loads")
    for key in CONFIG_BY_NAME.get(kind, ()):
        value = config.get(key)
        if not value:
            continue
        if not isinstance(value, str):
            raise UnsafeCheckpointError(f"{what} {config_path}: {key} must be a name, got {value!r}")
        if is_local(value) and Path(value).exists():
            _inside(Path(value), roots, f"{what} {config_path}: {key}")


def check_checkpoint(directory: str | Path, what: str, roots: list[Path] | None = None) -> None:
    """Check one checkpoint folder (config.json, model.safetensors, processor JSONs and their state files)."""
    directory = Path(directory)
    roots = roots or allowed_roots(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{what} checkpoint {directory} does not exist")
    _inside(directory, roots, what)
    config_path = directory / "config.json"
    config = None
    if config_path.exists():
        _inside(config_path, roots, what)
        config = _load_json(config_path, f"{what} config")
        check_config_names(config, config_path, roots, f"{what} config")
    kind = config.get("type") if config else None
    if kind is not None and not isinstance(kind, str):
        raise UnsafeCheckpointError(f"{what} config {config_path}: 'type' must be a string, got {kind!r}")
    weights = directory / "model.safetensors"
    if weights.exists() or weights.is_symlink():
        check_safetensors(weights, roots, f"{what} weights")
    for name in PROCESSOR_FILES:
        if (directory / name).exists() or (directory / name).is_symlink():
            check_processor_json(directory / name, roots, f"{what} processor", kind, config)


def check_bgr_checkpoint(directory: str | Path) -> None:
    """A ``bgr`` checkpoint: its own files, then its ``base/`` and ``value/`` sub-checkpoints (both required)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"bgr checkpoint {directory} does not exist")
    for sub in ("base", "value"):
        if not (directory / sub).is_dir():
            raise FileNotFoundError(f"bgr checkpoint {directory} has no {sub}/ sub-checkpoint")
    roots = allowed_roots(directory)
    check_checkpoint(directory, "bgr", roots)
    for sub in ("base", "value"):
        check_checkpoint(directory / sub, f"bgr {sub}", roots)


def check_any_checkpoint(path: str, revision: str | None = None) -> str:
    """Check a checkpoint folder or hub id as this plugin's loaders would, whatever its policy type; returns the
    type. For a config LeRobot's own parser would choke on (``lerobot-eval --policy.path`` reads ``config.json``
    before any plugin code runs, and its JSON error names no file), this names the file."""
    local = Path(local_checkpoint(path, revision))
    if not (local / "config.json").is_file():
        raise FileNotFoundError(f"{path}: no config.json, so this is not a LeRobot policy checkpoint")
    kind = _load_json(local / "config.json", "checkpoint config").get("type")
    if kind is not None and not isinstance(kind, str):
        raise UnsafeCheckpointError(f"{local / 'config.json'}: 'type' must be a string, got {kind!r}")
    if kind == "bgr":
        check_bgr_checkpoint(local)
    else:
        check_checkpoint(local, f"{kind or 'untyped'} checkpoint")
    return str(kind)
