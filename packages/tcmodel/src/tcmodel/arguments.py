"""Checks of command-line values that would otherwise fail late or not at all: a device torch
cannot use (a RuntimeError deep in the first forward), a negative --limit (zero samples and exit
0), an --out that cannot be written (found after the whole evaluation had run)."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

DEVICE_TYPES = ("cpu", "cuda", "mps")


def device_name(name: str, allow_auto: bool = False) -> str:
    """`name` if torch can run on it here, else ArgumentTypeError saying why."""
    import torch

    if allow_auto and name == "auto":
        return name
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        device = None
    if device is None or device.type not in DEVICE_TYPES:
        kinds = ("auto, " if allow_auto else "") + "cpu, cuda, cuda:N or mps"
        raise argparse.ArgumentTypeError(f"{name!r} is not a device ({kinds})")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise argparse.ArgumentTypeError(f"{name!r}: torch sees no CUDA GPU on this machine")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise argparse.ArgumentTypeError(
                f"{name!r}: this machine has {torch.cuda.device_count()} CUDA GPU(s)"
            )
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise argparse.ArgumentTypeError(f"{name!r}: MPS is not available on this machine")
    return name


def device_or_auto(name: str) -> str:
    return device_name(name, allow_auto=True)


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not at least 1")
    return value


def score_threshold(text: str) -> float:
    """A threshold on a softmax score, in [0, 1)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"{value} is not in [0, 1)")
    return value


class OutputError(ValueError):
    """An output file that cannot be written, found before any work is done."""


def check_writable(path: Path) -> None:
    """OutputError unless `path` can be created (or replaced) as a file. It is tried for real,
    since permission bits say nothing to root and nothing about a read-only mount; a file
    made only to try is removed again."""
    if path.is_dir():
        raise OutputError(f"{path} is a directory, not a file to write")
    existed = path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a"):
            pass
    except OSError as e:
        raise OutputError(f"cannot write {path}: {e.strerror or e}") from None
    if not existed:
        with contextlib.suppress(OSError):
            path.unlink()
