"""A randomly initialised CLIP, made offline, for ``multi_task_dit`` bases where pretrained CLIP cannot be
downloaded (tests, CPU timings).

LeRobot's ``multi_task_dit`` always builds a CLIP text encoder (and a vision encoder when it has cameras) with
``from_pretrained(<name>)``, and its preprocessor loads the tokenizer of the same name. :func:`save_clip` writes
such a model folder (``CLIPModel`` weights, config, and a byte-level BPE tokenizer with no merges: every byte is a
token, so different task strings give different tokens); :func:`install_in_hub_cache` files it in a Hugging Face
cache as repository ``repo_id``, so that with ``HF_HUB_OFFLINE=1`` every ``from_pretrained(repo_id)`` loads it the
way it would load ``openai/clip-vit-base-patch16`` from a warm cache. A checkpoint then names a hub id, as real
ones do, rather than a local path (which bgr's loader refuses outside the checkpoint).

Random weights prove the plumbing (encode, tokens, sampling, training), not language understanding.
"""

from __future__ import annotations

import shutil
from pathlib import Path

# the layer sizes of a tiny CLIP (seconds on a CPU) and of ViT-B/16 (the default of multi_task_dit: same compute
# as the pretrained model, for timings)
SIZES = {
    "tiny": {"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 2, "num_attention_heads": 2,
             "patch_size": 8, "image_size": 32, "projection_dim": 32},
    "vit-b-16": {"hidden_size": 768, "intermediate_size": 3072, "num_hidden_layers": 12, "num_attention_heads": 12,
                 "patch_size": 16, "image_size": 224, "projection_dim": 512, "text_hidden_size": 512,
                 "text_intermediate_size": 2048, "text_num_attention_heads": 8},
}  # fmt: skip


def _byte_symbols() -> list[str]:
    """The 256 printable symbols byte-level BPE (GPT-2, CLIP) writes the bytes 0..255 as."""
    printable = [*range(ord("!"), ord("~") + 1), *range(ord("¡"), ord("¬") + 1), *range(ord("®"), ord("ÿ") + 1)]
    extra = iter(range(256, 512))
    return [chr(b) if b in printable else chr(next(extra)) for b in range(256)]


def _byte_vocab() -> dict[str, int]:
    """CLIP's byte alphabet, each symbol alone and word-final, then the special tokens."""
    symbols = _byte_symbols()
    tokens = symbols + [s + "</w>" for s in symbols] + ["<|startoftext|>", "<|endoftext|>"]
    return {t: i for i, t in enumerate(tokens)}


def save_clip(directory: str | Path, size: str = "tiny", seed: int = 0) -> Path:
    """A randomly initialised CLIP (model, config, tokenizer) in ``directory``."""
    import torch
    from transformers import CLIPConfig, CLIPModel, CLIPTokenizer

    s = SIZES[size]
    vocab = _byte_vocab()
    text = {"vocab_size": len(vocab), "max_position_embeddings": 77, "bos_token_id": vocab["<|startoftext|>"],
            "eos_token_id": vocab["<|endoftext|>"], "pad_token_id": vocab["<|endoftext|>"],
            "hidden_size": s.get("text_hidden_size", s["hidden_size"]),
            "intermediate_size": s.get("text_intermediate_size", s["intermediate_size"]),
            "num_attention_heads": s.get("text_num_attention_heads", s["num_attention_heads"]),
            "num_hidden_layers": s["num_hidden_layers"]}  # fmt: skip
    vision = {k: s[k] for k in ("hidden_size", "intermediate_size", "num_hidden_layers", "num_attention_heads",
                                "patch_size", "image_size")}  # fmt: skip
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    CLIPModel(CLIPConfig(text_config=text, vision_config=vision, projection_dim=s["projection_dim"])).save_pretrained(
        directory
    )
    CLIPTokenizer(vocab=vocab, merges=[]).save_pretrained(directory)
    return directory


def install_in_hub_cache(model_dir: str | Path, repo_id: str, hub_cache: str | Path) -> Path:
    """File ``model_dir``'s files in the Hugging Face hub cache ``hub_cache`` (``$HF_HOME/hub``) as the main
    revision of model repository ``repo_id``; returns the snapshot folder."""
    commit = "0" * 40
    repo = Path(hub_cache) / ("models--" + repo_id.replace("/", "--"))
    snapshot = repo / "snapshots" / commit
    snapshot.mkdir(parents=True, exist_ok=True)
    for f in Path(model_dir).iterdir():
        if f.is_file():
            shutil.copy2(f, snapshot / f.name)
    (repo / "refs").mkdir(exist_ok=True)
    (repo / "refs" / "main").write_text(commit)
    return snapshot
