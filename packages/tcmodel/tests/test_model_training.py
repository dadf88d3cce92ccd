"""Training: the tiny preset overfits 16 samples; resume continues the same run."""

from __future__ import annotations

import csv
import time
from pathlib import Path

import pytest
import torch
from tcmodel.checkpoint import CheckpointError, read_checkpoint
from tcmodel.config import model_config
from tcmodel.synthetic import make_sample, memory_dataset
from tcmodel.train import TrainArgs, TrainError, train


def overfit(
    samples,
    out: Path,
    steps: int,
    val_every: int,
    lr: float = 1e-3,
    detector_lr: float = 1.0,
    detector_weight: float = 1.0,
    **overrides,
) -> tuple[dict, float]:
    """The tiny tc-grcnn-sr (its config's fields overridden by `overrides`) trained on
    `samples` alone (AdamW at `lr`, the detector's heads at `detector_lr` times it and its
    losses weighted `detector_weight`, cosine, batch 4): the run's summary, whose best
    validation ATS is on those same samples, and its seconds."""
    cfg = model_config("tc-grcnn-sr", "tiny")
    ds = memory_dataset(samples, cfg.input_size, cfg.depth_scale, cfg.holes_on_table)
    args = TrainArgs(
        shards=None,
        out=out,
        preset="tiny",
        steps=steps,
        batch_size=4,
        lr=lr,
        optimizer="adamw",
        schedule="cosine",
        warmup=20,
        val_every=val_every,
        progress=False,
        log_every=50,
        detector_lr=detector_lr,
        detector_weight=detector_weight,
        model_overrides=overrides,
    )
    t0 = time.perf_counter()
    summary = train(args, dataset=ds, val_samples=lambda: samples)
    return summary, time.perf_counter() - t0


@pytest.mark.slow
def test_tiny_overfits_16_samples(tmp_path):
    """Training ATS (predicted boxes, IoU >= 0.5) reaches 0.9 for tc-grcnn-sr on synthetic
    blocks: the quick check of the training path. Without the pairs' shape and size terms,
    with which 150 steps reached only 0.63-0.75 here (1.0 without; likely because a box's shape
    vector changes with the crop's random turn until the first look has learned to align it,
    which 16 samples of near-identical boxes do not teach in 150 steps; with the size term
    0.625, its blocks' sizes telling no pair from another); the test on generated samples below
    trains the default model."""
    samples = [make_sample(1, i) for i in range(16)]
    summary, elapsed = overfit(
        samples,
        tmp_path,
        steps=150,
        val_every=50,
        pair_shape=False,
        pair_size=False,
        pair_family=False,
    )
    print(
        f"overfit (synthetic): best training ATS {summary['best_val_ats']:.3f} in {elapsed:.0f} s"
    )
    assert summary["best_val_ats"] >= 0.9, f"training ATS only {summary['best_val_ats']}"
    assert (tmp_path / "best.pt").exists() and (tmp_path / "curves.png").exists()


@pytest.mark.slow
def test_tiny_overfits_16_generated_samples(generated_samples, tmp_path):
    """The same on 16 of tcgen's scenes (real part shapes, kinect noise), scored once, at the
    end. The issue asks for ATS >= 0.9 within 90 s of one core. What is slow to learn is the
    detector (the pair fits in 160 steps), so its heads train at 5 times the lr and its losses
    count 3 times in the trunk: 180 steps fit seeds 0, 1 and 2 (1.0, 1.0, 0.94 with the trunk
    reading heights above the table and the tiny preset's table-frame branch 16 wide; 80-84 s
    beside a training run on the other core), where 350 steps without took 142-190 s and 200
    fitted one seed of three (docs/model.md, "The detector's heads at a higher lr"); the time
    is printed, not asserted, as it depends on the load."""
    summary, elapsed = overfit(
        generated_samples,
        tmp_path,
        steps=180,
        val_every=180,
        lr=2e-3,
        detector_lr=5.0,
        detector_weight=3.0,
    )
    print(
        f"overfit (generated): best training ATS {summary['best_val_ats']:.3f} in {elapsed:.0f} s"
    )
    assert summary["best_val_ats"] >= 0.9, f"training ATS only {summary['best_val_ats']}"


def logged_run(shard_dir, tmp_path) -> dict:
    """A tiny run's arguments that log every step, for the resume tests."""
    return dict(
        shards=str(shard_dir),
        out=tmp_path,
        preset="tiny",
        progress=False,
        log_every=1,
        batch_size=2,
    )


def test_resume_continues_the_run(shard_dir, tmp_path):
    base = logged_run(shard_dir, tmp_path)
    before = train(TrainArgs(steps=3, **base))
    first = (tmp_path / "metrics.csv").read_text()
    first_wall = torch.load(tmp_path / "last.pt", weights_only=True)["wall_s"]
    summary = train(TrainArgs(steps=5, resume=True, **base))
    assert summary["steps"] == 5 and before["wall_s"] > 0
    # the run's time, summed over resumes: the checkpoints' unrounded seconds (the summaries'
    # are rounded to 0.1 s, and two more steps of the tiny preset can take less)
    assert torch.load(tmp_path / "last.pt", weights_only=True)["wall_s"] > first_wall > 0
    with open(tmp_path / "metrics.csv") as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == [1, 2, 3, 4, 5]
    assert (tmp_path / "metrics.csv").read_text().startswith(first)
    ckpt = torch.load(tmp_path / "last.pt", weights_only=True)
    assert ckpt["step"] == 5
    assert sum(p for _, p in ckpt["data_state"].values()) == 5 * 2  # 5 steps of batch 2


def test_resumed_run_is_the_unbroken_run(shard_dir, tmp_path):
    """Stopped after 2 steps and resumed to 4, a run trains the same weights as 4 steps at once:
    the data stream and the random draws (box jitter, the crops' turns, the detector's sampling)
    go on where they stopped. A constant lr, so the schedule does not depend on --steps."""
    runs = {}
    for name, parts in (("unbroken", (4,)), ("resumed", (2, 4))):
        base = logged_run(shard_dir, tmp_path / name)
        for steps in parts:
            train(TrainArgs(steps=steps, resume=True, schedule="constant", warmup=0, **base))
        with open(tmp_path / name / "metrics.csv") as f:
            losses = [r["loss"] for r in csv.DictReader(f)]
        runs[name] = losses, read_checkpoint(tmp_path / name / "last.pt")["model"]
    assert runs["resumed"][0] == runs["unbroken"][0]
    for key, weights in runs["unbroken"][1].items():
        assert torch.equal(runs["resumed"][1][key], weights), key


def test_resume_drops_the_rows_logged_after_its_checkpoint(shard_dir, tmp_path):
    """A run stopped between checkpoints had logged steps that the resumed run trains again:
    metrics.csv keeps each step once, the resumed run's."""
    base = logged_run(shard_dir, tmp_path)
    train(TrainArgs(steps=2, **base))
    at_two = (tmp_path / "last.pt").read_bytes()
    train(TrainArgs(steps=4, resume=True, **base))
    # as if stopped after logging step 4, before its checkpoint
    (tmp_path / "last.pt").write_bytes(at_two)
    train(TrainArgs(steps=5, resume=True, **base))
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5]
    assert all(r["loss"] for r in rows)


def test_resume_refuses_another_optimiser(shard_dir, tmp_path):
    """An AdamW run (the default) resumed as SGD would load AdamW's state into SGD (a KeyError
    deep in torch): it is refused up front, naming what differs."""
    base = dict(
        shards=str(shard_dir), out=tmp_path, preset="tiny", progress=False, steps=2, batch_size=2
    )
    train(TrainArgs(**base))
    with pytest.raises(CheckpointError, match=r"optimizer adamw \(now sgd\).*schedule cosine"):
        train(TrainArgs(resume=True, optimizer="sgd", schedule="constant", **{**base, "steps": 4}))
    assert train(TrainArgs(resume=True, **{**base, "steps": 4}))["steps"] == 4


def test_detector_warmup_trains_the_detector_alone(shard_dir, tmp_path):
    """In the warm-up the pair branch's losses count 0: its parameters get zero gradients while
    the detector's do not; after it, both learn."""
    from tcmodel.train import build, make_loader, train_one_step

    args = TrainArgs(
        shards=str(shard_dir), out=tmp_path, preset="tiny", batch_size=2, detector_warmup=1
    )
    run = build(args, None, torch.device("cpu"), 1, 0)
    batches = iter(make_loader(args, run, None, torch.device("cpu")))

    def gradient_norms() -> tuple[float, float]:
        def norm(module: torch.nn.Module) -> float:
            return sum(float(p.grad.abs().sum()) for p in module.parameters() if p.grad is not None)

        pair = sum(norm(getattr(run.model, m)) for m in ("heads", "relation", "pair_shape"))
        return pair, norm(run.model.rpn)

    losses = train_one_step(run, args, next(batches))
    pair, detector = gradient_norms()
    assert pair == 0.0 and detector > 0 and losses["fitness"] > 0  # computed, logged, not learned
    train_one_step(run, args, next(batches))
    pair, detector = gradient_norms()
    assert pair > 0 and detector > 0
    with pytest.raises(TrainError, match="--detector-warmup -1"):
        train(TrainArgs(shards=str(shard_dir), out=tmp_path, detector_warmup=-1))


def test_detector_lr_and_weight(shard_dir, tmp_path):
    """The detector's heads step at --detector-lr times the lr of everything else (the trunk
    included), and its losses count --detector-weight times in the sum a step minimises."""
    from tcmodel.model.losses import PAIR_LOSSES
    from tcmodel.train import build, make_loader, train_one_step

    args = TrainArgs(
        shards=str(shard_dir), out=tmp_path, preset="tiny", batch_size=2, warmup=0,
        schedule="constant", detector_lr=3.0, detector_weight=2.0,
    )  # fmt: skip
    run = build(args, None, torch.device("cpu"), 1, 0)
    losses = train_one_step(
        run, args, next(iter(make_loader(args, run, None, torch.device("cpu"))))
    )
    rest, detector = run.optimizer.param_groups
    assert rest["lr"] == pytest.approx(args.lr) and detector["lr"] == pytest.approx(3 * args.lr)
    faster = {id(p) for p in detector["params"]}
    assert all(id(p) in faster for p in run.model.tool_box_head.parameters())
    assert not any(id(p) in faster for p in run.model.trunk.parameters())
    pair = sum(v for k, v in losses.items() if k in PAIR_LOSSES)
    detected = sum(v for k, v in losses.items() if k not in (*PAIR_LOSSES, "loss"))
    assert detected > 0 and losses["loss"] == pytest.approx(pair + 2 * detected, rel=1e-5)
    with pytest.raises(TrainError, match="--detector-lr 0"):
        train(TrainArgs(shards=str(shard_dir), out=tmp_path, detector_lr=0.0))


def test_pair_lr(shard_dir, tmp_path):
    """--pair-lr steps the pairs' size and family terms, and nothing else, at its multiple of
    the lr; a model without either term is refused by the flag's name."""
    from tcmodel.train import build, make_loader, train_one_step

    args = TrainArgs(
        shards=str(shard_dir), out=tmp_path, preset="tiny", batch_size=2, warmup=0,
        schedule="constant", detector_lr=3.0, pair_lr=10.0,
    )  # fmt: skip
    run = build(args, None, torch.device("cpu"), 1, 0)
    train_one_step(run, args, next(iter(make_loader(args, run, None, torch.device("cpu")))))
    rest, detector, pair = run.optimizer.param_groups
    assert (rest["lr"], detector["lr"], pair["lr"]) == pytest.approx(
        (args.lr, 3 * args.lr, 10 * args.lr)
    )
    terms = [*run.model.pair_size.parameters(), *run.model.pair_family.parameters()]
    assert {id(p) for p in pair["params"]} == {id(p) for p in terms}
    assert not {id(p) for p in pair["params"]} & {id(p) for p in rest["params"]}
    with pytest.raises(TrainError, match=r"--pair-lr 10\.0: the model has no size or family"):
        build(
            TrainArgs(
                shards=str(shard_dir), out=tmp_path, preset="tiny", pair_lr=10.0,
                model_overrides={"pair_size": False, "pair_family": False},
            ),
            None, torch.device("cpu"), 1, 0,
        )  # fmt: skip
    with pytest.raises(TrainError, match="--pair-lr -1"):
        train(TrainArgs(shards=str(shard_dir), out=tmp_path, pair_lr=-1.0))
