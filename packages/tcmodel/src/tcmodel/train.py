"""`tcmodel train`: one process on a CPU or GPU, or one process per GPU (or CPU) under torchrun.

Each step reads a batch from the shard stream, computes the RPN and pair-branch losses on
ground-truth boxes (jittered), and takes an SGD step (momentum 0.9, lr 0.001 as the paper).
RUN/ receives last.pt (and best.pt when validating), metrics.csv and curves.png; a checkpoint
holds the data stream's position so that --resume continues the same stream.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader

from .checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from .config import model_config
from .data import Augment, Batch, DataState, ShardDataset, collate, resolve
from .evaluate import evaluate
from .model import TCGRCNN
from .predict import Predictor

LOSS_KEYS = ("rpn_objectness", "rpn_box", "box_class", "box_reg", "fitness", "attach", "quaternion")
CSV_FIELDS = ("step", "loss", *LOSS_KEYS, "lr", "samples_per_s", "val_ats")


@dataclass
class TrainArgs:
    shards: Any
    out: Path
    variant: str = "tc-grcnn-sr"
    preset: str = "small"
    steps: int = 1000
    batch_size: int = 2
    lr: float = 0.001
    optimizer: str = "sgd"  # "sgd" (momentum 0.9, the paper's) or "adamw"
    momentum: float = 0.9
    schedule: str = "constant"  # "constant" (the paper's) or "cosine" (to zero at --steps)
    warmup: int = 0  # steps of linear warm-up
    weight_decay: float = 1e-4
    clip: float = 10.0
    workers: int = 0
    seed: int = 0
    buffer: int = 64
    augment: bool = False
    val: Any = None
    val_every: int = 500
    val_samples: int = 100
    log_every: int = 10
    ckpt_every: int = 500
    resume: bool = False
    allow_incomplete: bool = False  # read a job whose manifest is not complete (and say so)
    device: str = "auto"
    progress: bool = True
    model_overrides: dict[str, Any] = field(default_factory=dict)


class TrainError(ValueError):
    """A training run that cannot start as asked."""


def setup_distributed() -> tuple[int, int, int]:
    """(rank, world size, local rank); starts the process group when run under torchrun, and
    joins one already started (Ray Train's TorchTrainer starts it before the training loop)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        world = torch.distributed.get_world_size()
        if world > 1:
            return torch.distributed.get_rank(), world, int(os.environ.get("LOCAL_RANK", "0"))
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend)
    if world > 1:
        return torch.distributed.get_rank(), world, int(os.environ.get("LOCAL_RANK", "0"))
    return 0, 1, 0


def pick_device(name: str, local_rank: int) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        torch.cuda.set_device(local_rank)
        return torch.device("cuda", local_rank)
    return torch.device(name)


def make_optimizer(args: TrainArgs, params: Iterable[torch.nn.Parameter]) -> torch.optim.Optimizer:
    if args.optimizer == "sgd":
        return torch.optim.SGD(
            params, lr=args.lr, momentum=args.momentum, weight_decay=args.weight_decay
        )
    if args.optimizer == "adamw":
        return torch.optim.AdamW(params, lr=args.lr, weight_decay=args.weight_decay)
    raise TrainError(f"unknown optimizer {args.optimizer!r}; one of sgd, adamw")


def lr_factor(args: TrainArgs, step: int) -> float:
    """Multiplier of --lr at `step` (0-based): linear warm-up, then constant or cosine."""
    if args.warmup > 0 and step < args.warmup:
        return (step + 1) / args.warmup
    if args.schedule == "cosine":
        span = max(1, args.steps - args.warmup)
        return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - args.warmup) / span)))
    if args.schedule != "constant":
        raise TrainError(f"unknown schedule {args.schedule!r}; one of constant, cosine")
    return 1.0


def fingerprint(model: torch.nn.Module) -> list[float]:
    """Two numbers that differ if the weights do: to check that DDP ranks stayed in step."""
    with torch.no_grad():
        flat = torch.cat([p.detach().double().flatten().cpu() for p in model.parameters()])
    return [float(flat.sum()), float((flat * flat).sum())]


def write_curves(csv_path: Path, png_path: Path) -> None:
    """Loss curves (log scale) and validation ATS over steps, from metrics.csv."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    steps = [int(r["step"]) for r in rows]
    for key in ("loss", *LOSS_KEYS):
        vals = [(s, float(r[key])) for s, r in zip(steps, rows, strict=True) if r.get(key)]
        if vals:
            ax.plot(*zip(*vals, strict=True), label=key, lw=1.5 if key == "loss" else 1)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_title("training losses")
    ax.legend(fontsize=8)
    val = [(s, float(r["val_ats"])) for s, r in zip(steps, rows, strict=True) if r.get("val_ats")]
    if val:
        bx.plot(*zip(*val, strict=True), marker="o")
    bx.set_ylim(0, 1)
    bx.set_xlabel("step")
    bx.set_title("validation ATS" if val else "validation ATS (no --val given)")
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)


class Logger:
    """metrics.csv rows, appended across resumed runs (rank 0 only)."""

    def __init__(self, path: Path, resume: bool) -> None:
        self.path = path
        if not (resume and path.exists()):
            with open(path, "w", newline="") as f:
                csv.writer(f).writerow(CSV_FIELDS)

    def write(self, row: dict[str, Any]) -> None:
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([_fmt(row.get(k)) for k in CSV_FIELDS])


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def train(
    args: TrainArgs,
    dataset: ShardDataset | None = None,
    val_samples: Callable[[], Iterable[Any]] | None = None,
) -> dict[str, Any]:
    """Train as `args` says; returns a summary (also written to RUN/train_summary.json).

    `dataset` and `val_samples` replace the shards named in `args` (tests use in-memory data).
    """
    joined = torch.distributed.is_available() and torch.distributed.is_initialized()
    rank, world, local_rank = setup_distributed()
    device = pick_device(args.device, local_rank)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    last = out / "last.pt"

    cfg = model_config(args.variant, args.preset, **args.model_overrides)
    start_step, data_state, best, ckpt = 0, DataState(), -1.0, None
    wall_before, t_start = 0.0, time.perf_counter()  # training seconds, summed over resumes
    if args.resume and last.exists():
        ckpt = read_checkpoint(last)
        if ckpt["config"].variant != args.variant or ckpt["config"].preset != args.preset:
            raise CheckpointError(
                f"{last} is a {ckpt['config'].variant} / {ckpt['config'].preset} run; "
                f"cannot resume it as {args.variant} / {args.preset}"
            )
        cfg = ckpt["config"]
        start_step = int(ckpt["step"])
        data_state = DataState.from_dict(ckpt.get("data_state", {}))
        best = float(ckpt.get("best_val_ats", -1.0))
        wall_before = float(ckpt.get("wall_s", 0.0))
    elif args.resume and rank == 0:
        print(f"no {last} to resume from; starting a new run")

    torch.manual_seed(args.seed)  # the same initial weights on every rank
    model = TCGRCNN(cfg).to(device)
    optimizer = make_optimizer(args, model.parameters())
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
    net: torch.nn.Module = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[local_rank] if device.type == "cuda" else None
        )

    if dataset is None:
        dataset = ShardDataset(
            args.shards,
            cfg.input_size,
            cfg.depth_scale,
            paths=resolve(args.shards, args.allow_incomplete),
            shuffle=True,
            buffer=args.buffer,
            seed=args.seed,
            augment=Augment() if args.augment else None,
        )
    dataset.resume(data_state)
    loader = DataLoader(
        dataset,
        batch_size=args.batch_size,
        collate_fn=collate,
        num_workers=args.workers,
        persistent_workers=False,
        pin_memory=device.type == "cuda",
    )
    if val_samples is None and args.val is not None:
        from .evaluate import iter_samples

        val_paths = resolve(args.val, args.allow_incomplete)

        def val_samples() -> Iterable[Any]:
            return iter_samples(val_paths, args.val_samples)

    logger = Logger(out / "metrics.csv", args.resume and ckpt is not None) if rank == 0 else None
    bar = None
    if rank == 0 and args.progress:
        from tqdm import tqdm

        bar = tqdm(total=args.steps, initial=start_step, desc=f"train {cfg.variant}", unit="step")

    def checkpoint(path: Path, step: int) -> None:
        states = [data_state]
        if world > 1:
            gathered: list[Any] = [None] * world
            torch.distributed.all_gather_object(gathered, data_state.to_dict())
            states = [DataState.from_dict(g) for g in gathered]
        if rank == 0:
            merged = DataState()
            for s in states:
                merged.merge(s)
            save_checkpoint(
                path,
                {
                    "model_config": cfg.to_dict(),
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "step": step,
                    "data_state": merged.to_dict(),
                    "best_val_ats": best,
                    "wall_s": wall_before + time.perf_counter() - t_start,
                    "train_args": {
                        k: str(v) if isinstance(v, Path) else v
                        for k, v in asdict(args).items()
                        if k not in ("shards", "val")
                    },
                },
            )

    step = start_step
    sums: dict[str, float] = {}
    seen, t_last = 0, time.perf_counter()
    net.train()
    batches = iter(loader)
    while step < args.steps:
        batch: Batch = next(batches).to(device)
        result = net(batch.tool, batch.parts, batch.targets)
        loss = torch.stack(list(result.losses.values())).sum()
        if not math.isfinite(float(loss.detach())):
            raise TrainError(f"loss is {float(loss)} at step {step + 1}; lower --lr")
        for group in optimizer.param_groups:
            group["lr"] = args.lr * lr_factor(args, step)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if args.clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), args.clip)
        optimizer.step()
        step += 1
        data_state.update(batch.meta)
        seen += len(batch) * world
        for k, v in result.losses.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach())
        sums["loss"] = sums.get("loss", 0.0) + float(loss.detach())
        sums["n"] = sums.get("n", 0.0) + 1

        val_ats = None
        if val_samples is not None and (step % args.val_every == 0 or step == args.steps):
            improved = False
            if rank == 0:
                model.eval()
                val_ats = evaluate(Predictor(model, cfg, device), val_samples())["ats"]
                model.train()
                improved = val_ats is not None and val_ats > best
                best = max(best, val_ats) if val_ats is not None else best
            if world > 1:  # every rank must take part in the gather inside checkpoint()
                flag = [improved, best]
                torch.distributed.broadcast_object_list(flag, src=0)
                improved, best = flag
            if improved:
                checkpoint(out / "best.pt", step)

        if step % args.log_every == 0 or step == args.steps or val_ats is not None:
            now = time.perf_counter()
            row = {k: v / sums["n"] for k, v in sums.items() if k != "n"}
            row.update(
                step=step,
                lr=optimizer.param_groups[0]["lr"],
                samples_per_s=seen / max(now - t_last, 1e-9),
                val_ats=val_ats,
            )
            if logger is not None:
                logger.write(row)
            if bar is not None:
                bar.set_postfix(loss=f"{row['loss']:.3f}", samples_s=f"{row['samples_per_s']:.1f}")
            sums, seen, t_last = {}, 0, now
        if bar is not None:
            bar.update(1)
        if step % args.ckpt_every == 0 or step == args.steps:
            checkpoint(last, step)
    if bar is not None:
        bar.close()

    prints = [fingerprint(model)]
    if world > 1:
        prints = [None] * world  # type: ignore[list-item]
        torch.distributed.all_gather_object(prints, fingerprint(model))
    summary = {
        "variant": cfg.variant,
        "preset": cfg.preset,
        "steps": step,
        "world_size": world,
        "rank": rank,
        "best_val_ats": best if best >= 0 else None,
        "wall_s": round(wall_before + time.perf_counter() - t_start, 1),
        "rank_fingerprints": prints,
    }
    if rank == 0:
        (out / "train_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        write_curves(out / "metrics.csv", out / "curves.png")
    if world > 1:
        torch.distributed.barrier()
        if not joined:  # a group someone else started is theirs to end
            torch.distributed.destroy_process_group()
    return summary
