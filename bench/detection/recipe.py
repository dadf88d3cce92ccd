"""One recipe run for docs/model.md's table: `tcmodel train` on TRAIN (with any model config
field overridden, which the CLI cannot), then box AP50 and ATS on VAL with the model's own
boxes and on the labelled ones.

    .venv/bin/python bench/detection/recipe.py --train /work/runs/geo/train --val VAL \
        --out RUN --steps 800 [--batch-size 2] [--lr 1e-3] [--optimizer adamw] \
        [--schedule cosine] [--warmup 100] [--set fpn_channels=32]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from overfit import overrides
from tcmodel.evaluate import evaluate_checkpoint
from tcmodel.train import TrainArgs, train


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--train", required=True)
    p.add_argument("--val", required=True)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--preset", default="small")
    p.add_argument("--steps", type=int, default=800)
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--optimizer", default="adamw")
    p.add_argument("--schedule", default="cosine")
    p.add_argument("--warmup", type=int, default=100)
    p.add_argument("--set", nargs="*", default=[], help="model config KEY=JSON")
    a = p.parse_args()
    torch.set_num_threads(1)
    args = TrainArgs(
        shards=a.train,
        out=a.out,
        preset=a.preset,
        steps=a.steps,
        batch_size=a.batch_size,
        lr=a.lr,
        optimizer=a.optimizer,
        schedule=a.schedule,
        warmup=a.warmup,
        progress=False,
        log_every=50,
        ckpt_every=a.steps,
        model_overrides=overrides(a.set),
    )
    t0 = time.perf_counter()
    train(args)
    minutes = (time.perf_counter() - t0) / 60
    own = evaluate_checkpoint(a.out / "last.pt", a.val)
    labelled = evaluate_checkpoint(a.out / "last.pt", a.val, gt_boxes=True)
    print(
        json.dumps(
            {
                "set": a.set,
                "steps": a.steps,
                "batch_size": a.batch_size,
                "lr": a.lr,
                "optimizer": a.optimizer,
                "schedule": a.schedule,
                "warmup": a.warmup,
                "train_min": round(minutes, 2),
                "box_ap50": own["box_ap50"],
                "ats": own["ats"],
                "ats_labelled_boxes": labelled["ats"],
            }
        )
    )


if __name__ == "__main__":
    main()
