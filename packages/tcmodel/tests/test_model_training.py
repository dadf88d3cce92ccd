"""Training: the tiny preset overfits 16 samples; resume continues the same run."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import pytest
from tcmodel.checkpoint import CheckpointError
from tcmodel.config import model_config
from tcmodel.data import ShardDataset
from tcmodel.synthetic import MemoryReader, make_sample
from tcmodel.train import TrainArgs, train


@pytest.mark.slow
def test_tiny_overfits_16_samples(tmp_path):
    """Training ATS (predicted boxes, IoU >= 0.5) reaches 0.9 for tc-grcnn-sr."""
    samples = [make_sample(1, i) for i in range(16)]
    cfg = model_config("tc-grcnn-sr", "tiny")
    reader = MemoryReader(samples)
    ds = ShardDataset(
        None,
        cfg.input_size,
        cfg.depth_scale,
        buffer=16,
        seed=0,
        reader=lambda _: reader,
        paths=[Path("memory")],
    )
    args = TrainArgs(
        shards=None,
        out=tmp_path,
        preset="tiny",
        steps=300,
        batch_size=4,
        lr=1e-3,
        optimizer="adamw",
        schedule="cosine",
        warmup=20,
        val_every=50,
        progress=False,
        log_every=50,
    )
    t0 = time.perf_counter()
    summary = train(args, dataset=ds, val_samples=lambda: samples)
    elapsed = time.perf_counter() - t0
    assert summary["best_val_ats"] >= 0.9, f"training ATS only {summary['best_val_ats']}"
    assert (tmp_path / "best.pt").exists() and (tmp_path / "curves.png").exists()
    print(f"overfit: best training ATS {summary['best_val_ats']:.3f} in {elapsed:.0f} s")


def test_resume_continues_the_run(shard_dir, tmp_path):
    base = dict(shards=str(shard_dir), out=tmp_path, preset="tiny", progress=False, log_every=1)
    before = train(TrainArgs(steps=3, **base))
    first = (tmp_path / "metrics.csv").read_text()
    summary = train(TrainArgs(steps=5, resume=True, **base))
    assert summary["steps"] == 5
    assert summary["wall_s"] > before["wall_s"] > 0  # the run's time, summed over resumes
    with open(tmp_path / "metrics.csv") as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == [1, 2, 3, 4, 5]
    assert (tmp_path / "metrics.csv").read_text().startswith(first)

    import torch

    ckpt = torch.load(tmp_path / "last.pt", weights_only=True)
    assert ckpt["step"] == 5
    assert sum(p for _, p in ckpt["data_state"].values()) == 5 * 2  # 5 steps of batch 2


def test_resume_refuses_another_optimiser(shard_dir, tmp_path):
    """An AdamW run resumed as SGD would load AdamW's state into SGD (a KeyError deep in torch):
    it is refused up front, naming what differs."""
    base = dict(shards=str(shard_dir), out=tmp_path, preset="tiny", progress=False, steps=2)
    train(TrainArgs(optimizer="adamw", schedule="cosine", **base))
    with pytest.raises(CheckpointError, match=r"optimizer adamw \(now sgd\).*schedule cosine"):
        train(TrainArgs(resume=True, **{**base, "steps": 4}))
    assert (
        train(TrainArgs(resume=True, optimizer="adamw", schedule="cosine", **{**base, "steps": 4}))[
            "steps"
        ]
        == 4
    )
