"""The command line that verifier.py and end_look.py share: `cache` a model's outputs on some
shards once, then `fit` a small network on the caches of three sets (train, early-stopping
validation, test), so that a fit takes minutes and the model's forward runs once per sample."""

from __future__ import annotations

import argparse
from typing import Any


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
