"""The overfit test as a measurement: the tiny preset trained on the samples of one shard and
scored on them (training ATS with the model's own boxes, box AP50, and ATS on the labels'
boxes, which tells a detector still learning from a pair still learning), with any model
config field overridden, for docs/model.md's tables.

    .venv/bin/python bench/detection/overfit.py --shard 16.mcap --out RUN --steps 350 \
        [--lr 1e-3] [--seed 0] [--detector-warmup 0] [--detector-lr 1] [--detector-weight 1] \
        [--set rpn_post_nms=[120,60] box_sampling=2]

The shard: `tcgen.generate.generate_sample(GeneratorConfig(resolution=(160, 120)), 21, i)` for
i < 16 written with `tcgen.shards.write_shard`, the test's samples.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from tcmodel.config import model_config
from tcmodel.evaluate import evaluate, iter_samples
from tcmodel.predict import load
from tcmodel.synthetic import memory_dataset
from tcmodel.train import TrainArgs, train


def overrides(pairs: list[str]) -> dict:
    """KEY=JSON pairs -> ModelConfig overrides (lists become tuples)."""
    out = {}
    for kv in pairs:
        key, value = kv.split("=", 1)
        v = json.loads(value)
        out[key] = tuple(v) if isinstance(v, list) else v
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shard", required=True)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--steps", type=int, default=350)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--detector-warmup", type=int, default=0)
    p.add_argument("--detector-lr", type=float, default=1.0)
    p.add_argument("--detector-weight", type=float, default=1.0)
    p.add_argument("--val-every", type=int, default=50)
    p.add_argument("--set", nargs="*", default=[], help="model config KEY=JSON")
    a = p.parse_args()
    torch.set_num_threads(1)
    samples = list(iter_samples(a.shard))
    extra = overrides(a.set)
    cfg = model_config("tc-grcnn-sr", "tiny", **extra)
    ds = memory_dataset(samples, cfg.input_size, cfg.depth_scale, cfg.holes_on_table)
    args = TrainArgs(
        shards=None,
        out=a.out,
        preset="tiny",
        steps=a.steps,
        batch_size=a.batch_size,
        lr=a.lr,
        optimizer="adamw",
        schedule="cosine",
        warmup=20,
        val_every=a.val_every,
        progress=False,
        log_every=25,
        seed=a.seed,
        detector_warmup=a.detector_warmup,
        detector_lr=a.detector_lr,
        detector_weight=a.detector_weight,
        model_overrides=extra,
    )
    t0 = time.perf_counter()
    summary = train(args, dataset=ds, val_samples=lambda: samples)
    seconds = time.perf_counter() - t0
    predictor = load(a.out / "last.pt")
    report = evaluate(predictor, samples)
    on_labels = evaluate(predictor, samples, gt_boxes=True)
    print(
        json.dumps(
            {
                "set": a.set,
                "steps": a.steps,
                "lr": a.lr,
                "seed": a.seed,
                "detector_lr": a.detector_lr,
                "detector_weight": a.detector_weight,
                "ats": report["ats"],
                "best_val_ats": summary["best_val_ats"],
                "box_ap50": report["box_ap50"],
                "gt_boxes_ats": on_labels["ats"],
                "train_s": round(seconds, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
