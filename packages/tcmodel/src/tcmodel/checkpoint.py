"""Checkpoints: weights, optimiser, step, model config and data-stream state in one file.

Written to a temporary name and renamed, so a checkpoint that exists is complete. Loading checks
that the file is a tcmodel checkpoint and, where asked, of the expected variant, with a message
that says what is wrong rather than a key error deep in `load_state_dict`.

torch's zip format does not check the tensors' bytes: a checkpoint with flipped bytes loads and
predicts garbage. So a checkpoint (version 2) carries the sha256 of all its tensors, names,
dtypes and shapes included, and loading recomputes it. Version 1 files, written before, have
none and load unchecked.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from .config import ConfigError, ModelConfig

FORMAT = "tcmodel-checkpoint"
VERSION = 2
READS = (1, 2)  # 1: no tensor sha256
DIGEST_KEY = "tensors_sha256"


class CheckpointError(ValueError):
    """A checkpoint that is missing, not ours, or not the model asked for."""


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> Path:
    """Write `state` (with `model_config`, `model`, ...) atomically to `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    state = {k: v for k, v in state.items() if k not in ("format", "version", DIGEST_KEY)}
    digest = tensors_sha256(state)
    torch.save({"format": FORMAT, "version": VERSION, **state, DIGEST_KEY: digest}, tmp)
    os.replace(tmp, path)
    return path


def tensors_sha256(state: Any) -> str:
    """sha256 over every tensor in a (nested) checkpoint dict: key path, dtype, shape, bytes."""
    h = hashlib.sha256()
    _feed(h, state, "")
    return h.hexdigest()


def _feed(h: Any, obj: Any, key: str) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"{key}:{t.dtype}:{tuple(t.shape)}\n".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(obj, Mapping):
        for k in sorted(obj, key=str):
            _feed(h, obj[k], f"{key}/{k}")
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            _feed(h, v, f"{key}/{i}")


def read_checkpoint(path: str | Path, variant: str | None = None) -> dict[str, Any]:
    """The checkpoint's dict, checked; `variant` (if given) must be the checkpoint's."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a file that is not a checkpoint
        raise CheckpointError(f"{path} is not a readable tcmodel checkpoint: {e}") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a tcmodel checkpoint")
    if ckpt.get("version") not in READS:
        raise CheckpointError(
            f"{path} is checkpoint format version {ckpt.get('version')}; "
            f"this tcmodel reads {', '.join(map(str, READS))}"
        )
    if ckpt["version"] >= 2:
        body = {k: v for k, v in ckpt.items() if k not in ("format", "version", DIGEST_KEY)}
        if ckpt.get(DIGEST_KEY) != tensors_sha256(body):
            raise CheckpointError(
                f"{path} is corrupt: its tensors do not match the sha256 it was saved with"
            )
    try:
        cfg = ModelConfig.from_dict(ckpt["model_config"])
    except (ConfigError, KeyError, TypeError) as e:
        raise CheckpointError(f"{path} has an unusable model config: {e}") from None
    if variant is not None and cfg.variant != variant:
        raise CheckpointError(
            f"{path} is a {cfg.variant} checkpoint ({cfg.preset} preset), not {variant}"
        )
    ckpt["config"] = cfg
    return ckpt


# how a checkpoint's weights were trained, kept by `export_checkpoint`; a graft
# (bench/geometry/graft.py) also says what was put in
TRAINING_RECORD = ("step", "best_val_ats", "wall_s", "train_args", "grafted")


def save_with_record(
    out: str | Path, saved: dict[str, Any], model: Any, key: str, how: str
) -> Path:
    """`model`'s weights saved to `out` with `saved`'s config and training record, and under
    `grafted`'s `key` how they were changed (`tcmodel refit`, the bench scripts' grafts and
    retrainings; `export_checkpoint` keeps it beside the earlier ones)."""
    record = {k: saved[k] for k in ("model_config", *TRAINING_RECORD) if k in saved}
    record["grafted"] = {**record.get("grafted", {}), key: how}
    return save_checkpoint(out, {**record, "model": model.state_dict()})


def export_checkpoint(src: str | Path, dst: str | Path, half: bool = True) -> Path:
    """A checkpoint for shipping: the weights (float16 when `half`) and the model config, without
    the optimiser and data-stream state that only resuming needs; loads like any checkpoint.

    Beside it, DST with the suffix .json: the model config and how it was trained, to read
    without torch."""
    ckpt = read_checkpoint(src)
    weights = {
        k: v.half() if half and v.is_floating_point() else v for k, v in ckpt["model"].items()
    }
    keep = {k: ckpt[k] for k in TRAINING_RECORD if k in ckpt}
    info = {
        "model_config": ckpt["model_config"],
        **keep,
        "weights": "float16" if half else "float32",
    }
    path = save_checkpoint(dst, {"model_config": ckpt["model_config"], "model": weights, **keep})
    path.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
    return path


def build_model(ckpt: dict[str, Any]) -> torch.nn.Module:
    """The model of a checkpoint read by `read_checkpoint`, with its weights, in eval mode."""
    from .model import TCGRCNN

    model = TCGRCNN(ckpt["config"])
    have = model.state_dict()
    wrong = [k for k, v in ckpt["model"].items() if k in have and tuple(v.shape) != have[k].shape]
    if wrong:
        k = wrong[0]
        raise CheckpointError(
            f"checkpoint weights do not fit a {ckpt['config'].variant} model "
            f"({ckpt['config'].preset} preset): {len(wrong)} of other shapes, e.g. {k} is "
            f"{tuple(ckpt['model'][k].shape)} in the file, {tuple(have[k].shape)} in the model"
        )
    missing, unexpected = model.load_state_dict(ckpt["model"], strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint weights do not fit a {ckpt['config'].variant} model "
            f"({len(missing)} missing, {len(unexpected)} unexpected, e.g. "
            f"{(missing or unexpected)[0]})"
        )
    return model.eval()
