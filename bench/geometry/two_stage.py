"""The command line that verifier.py and end_look.py share: `cache` a model's outputs on some
shards once, then `fit` a small network on the caches of three sets (train, early-stopping
validation, test), so that a fit takes minutes and the model's forward runs once per sample."""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterator
from typing import Any

import torch
from tcgen.shards import ShardReader
from tcmodel.predict import labelled_boxes
from tcrobot.trials import tasks_of


def cache_and_fit(description: str) -> tuple[argparse.ArgumentParser, Any, ...]:
    """(the parser, its subparsers (for more commands), its `cache` and `fit` subparsers, each
    with the shared flags)."""
    ap = argparse.ArgumentParser(description=description)
    sub = ap.add_subparsers(dest="command", required=True)
    cache = sub.add_parser("cache", help="the model's outputs on some shards -> a .npz")
    cache.add_argument("--ckpt", required=True)
    cache.add_argument("--shards", required=True)
    cache.add_argument("--limit", type=int, default=500)
    cache.add_argument("--out", required=True)
    fit = sub.add_parser("fit", help="fit on one cache, early-stop on another, score a third")
    fit.add_argument("--train", required=True)
    fit.add_argument("--val", required=True)
    fit.add_argument("--test", required=True)
    fit.add_argument("--seed", type=int, default=0)
    return ap, sub, cache, fit


def on_labels_boxes(
    predictor: Any, shards: str, limit: int
) -> Iterator[tuple[int, Any, Any, list[int]]]:
    """Each sample's task number, the sample, the model's outputs on the labels' boxes and the
    target parts' positions among the sample's parts, in target order; progress every 100."""
    readers: dict[str, ShardReader] = {}
    start = time.perf_counter()
    for n, (shard, k) in enumerate(tasks_of(shards, limit)):
        s = readers.setdefault(shard, ShardReader(shard))[k]
        with torch.no_grad():
            out, _ = predictor.outputs(s.tool_depth, s.parts_depth, s.camera, labelled_boxes(s))
        position = {p.index: j for j, p in enumerate(s.parts)}
        yield n, s, out, [position[i] for i in s.target.parts]
        if (n + 1) % 100 == 0:
            print(f"{n + 1} samples ({time.perf_counter() - start:.0f} s)", flush=True)


def right_ones_nll(scores: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """The mean over rows of -log of the softmax's probability of the row's right choices
    together (`right` a boolean mask like `scores`): with several right answers, none is forced
    above the others. Rows with no right choice are the caller's to drop."""
    chosen = torch.logsumexp(scores.masked_fill(~right, -1e9), 1)
    return (torch.logsumexp(scores, 1) - chosen).mean()
