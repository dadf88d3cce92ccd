"""`tcmodel refit`'s record kept on disk, so that fits of the pairs' size and family terms on
more samples, or with other settings, can be measured without recording the model again:

    .venv/bin/python bench/pairs/refit_record.py record --ckpt RUN/last.pt \
        --shards data/train --samples 10000 --out train_a.pt [--ends]
    .venv/bin/python bench/pairs/refit_record.py fit --ckpt RUN/last.pt \
        --train train_a.pt train_b.pt [--samples N] --val val_fit.pt [--epochs 35] \
        [--seeds 0 1 2] [--batch 32] [--lr 1e-3] [--save refit.pt] [--no-ends] \
        [--keep-above 0.9]

`record --ends` records the parts' end sizes beside their sizes (`ModelConfig.pair_ends`), and
`fit` fits terms that read them on such a record, or without them with `--no-ends` (without
the ends' slants alone with `--no-slant`), so that they are measured on one record. `fit`
prints each seed's validation ATS (labels' boxes) by epoch and the best, as `tcmodel refit`
keeps it, and with several seeds the ATS of their mean logit (an ensemble of the fits);
`--save` writes the model with the first seed's terms, as `tcmodel refit --out` does.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import torch
from tcmodel.arguments import score_threshold
from tcmodel.checkpoint import read_checkpoint
from tcmodel.config import REFIT_EPOCHS
from tcmodel.evaluate import iter_samples
from tcmodel.model.sizes import END_NUMBERS, SIZE_DIM
from tcmodel.refit import (
    CONFIDENT,
    Record,
    Terms,
    ats_above,
    fit,
    record,
    save_with_terms,
    with_both_terms,
)
from torch import Tensor, nn

FIELDS = [f.name for f in dataclasses.fields(Record) if f.init]


def save_record(r: Record, path: Path) -> None:
    torch.save({k: getattr(r, k) for k in FIELDS}, path)


def load_record(path: Path) -> Record:
    return Record(**torch.load(path))


def without_ends(r: Record) -> Record:
    """The record with only the sizes a model without `pair_ends` reads."""
    return dataclasses.replace(
        r, part_size=r.part_size[:, :SIZE_DIM], tool_size=r.tool_size[:, :SIZE_DIM]
    )


def without_slants(r: Record) -> Record:
    """The record with its parts' end slants zeroed (no input for the terms that read them)."""
    slants = list(range(SIZE_DIM + END_NUMBERS - 1, r.part_size.shape[1], END_NUMBERS))
    part_size = r.part_size.clone()
    part_size[:, slants] = 0.0
    return dataclasses.replace(r, part_size=part_size)


def joined(records: list[Record], samples: int | None) -> Record:
    """The records end to end, cut to their first `samples` samples."""
    whole = Record(
        [n for r in records for n in r.counts],
        *(torch.cat([getattr(r, k) for r in records]) for k in FIELDS[1:]),
    )
    if samples is None or samples >= len(whole):
        return whole
    return whole.batch(torch.arange(samples))


class Mean(nn.Module):
    """Several fits' terms as one: the mean of their logits."""

    def __init__(self, fits: list[Terms]) -> None:
        super().__init__()
        self.fits = nn.ModuleList(fits)

    def forward(self, r: Record) -> Tensor:
        return torch.stack([f(r) for f in self.fits]).mean(0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("--ckpt", required=True)
    r.add_argument("--shards", required=True, nargs="+")
    r.add_argument("--samples", type=int, default=None)
    r.add_argument("--out", required=True, type=Path)
    r.add_argument("--ends", action="store_true", help="record the parts' end sizes too")
    f = sub.add_parser("fit")
    f.add_argument("--ckpt", required=True)
    f.add_argument("--train", required=True, nargs="+", type=Path)
    f.add_argument("--val", required=True, type=Path)
    f.add_argument("--samples", type=int, default=None)
    f.add_argument("--epochs", type=int, default=REFIT_EPOCHS)
    f.add_argument("--seeds", type=int, nargs="+", default=[0])
    f.add_argument("--batch", type=int, default=32)
    f.add_argument("--lr", type=float, default=1e-3)
    f.add_argument("--save", type=Path, default=None)
    f.add_argument(
        "--keep-above",
        type=score_threshold,
        default=0.0,
        help="keep the best validation ATS-T(T) (0: ATS)",
    )
    f.add_argument("--no-ends", action="store_true", help="leave a record's end sizes unread")
    f.add_argument("--no-slant", action="store_true", help="and of them the ends' slants")
    a = p.parse_args()
    torch.set_num_threads(1)
    saved = read_checkpoint(a.ckpt)
    t0 = time.perf_counter()
    if a.cmd == "record":
        model = with_both_terms(saved, a.ends)
        rec = record(model, iter_samples(a.shards, a.samples), progress=True)
        save_record(rec, a.out)
        print(json.dumps({"out": str(a.out), "samples": len(rec), "s": time.perf_counter() - t0}))
        return
    train = joined([load_record(t) for t in a.train], a.samples)
    val = load_record(a.val)
    recorded = {r.part_size.shape[1] > SIZE_DIM for r in (train, val)}
    if len(recorded) > 1:
        p.error("record the training and validation sets alike, both with --ends or neither")
    if a.no_slant and a.save is not None:
        p.error("--no-slant --save: the saved model would read the slants its terms never saw")
    if a.no_ends and saved["config"].pair_ends:
        p.error("--no-ends: this model's own config reads the ends")
    ends = recorded.pop() and not a.no_ends
    if not ends:
        train, val = without_ends(train), without_ends(val)
    elif a.no_slant:
        train, val = without_slants(train), without_slants(val)
    model = with_both_terms(saved, ends)
    fits = []
    for seed in a.seeds:
        terms, history = fit(
            model.cfg,
            train,
            val,
            a.epochs,
            a.batch,
            a.lr,
            seed,
            progress=True,
            keep_above=a.keep_above,
        )
        fits.append(terms)
        print(
            json.dumps(
                {
                    "train_samples": len(train),
                    "ends": ends,
                    "slant": ends and not a.no_slant,
                    "seed": seed,
                    "best_epoch": history["best_epoch"],
                    "kept_by": history["kept_by"],
                    "val_ats": history["val_ats"],
                    f"val_ats_t{CONFIDENT}": history[f"val_ats_t{CONFIDENT}"],
                    "val_ats_by_epoch": [round(v, 4) for v in history["val_ats_by_epoch"]],
                    "val_ats_t_by_epoch": [
                        round(v, 4) for v in history[f"val_ats_t{CONFIDENT}_by_epoch"]
                    ],
                    "s": round(time.perf_counter() - t0, 1),
                }
            ),
            flush=True,
        )
    if len(fits) > 1:
        v, sure = ats_above(Mean(fits), val, [0.0, CONFIDENT])
        print(json.dumps({"ensemble": a.seeds, "val_ats": v, f"val_ats_t{CONFIDENT}": sure}))
    if a.save is not None:
        how = f"bench/pairs/refit_record.py fit: {len(train)} training samples, seed {a.seeds[0]}"
        save_with_terms(a.save, saved, model, fits[0], how)


if __name__ == "__main__":
    main()
