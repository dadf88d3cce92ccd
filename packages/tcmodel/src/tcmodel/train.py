"""`tcmodel train`: one process on a CPU or GPU, or one process per GPU (or CPU) under torchrun.

Each step reads a batch from the shard stream, computes the RPN's, the box stage's and the pair
branch's losses on ground-truth boxes (jittered), and takes an SGD step (momentum 0.9, lr 0.001
as the paper). The parts, in the manner of torchvision's detection references: `build` (fresh
or restored), `train_one_step`, `validate` and a `Checkpointer`; `train` only sequences them.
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
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader

from .checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from .config import ModelConfig, model_config
from .data import Augment, Batch, DataState, ShardDataset, collate, resolve
from .evaluate import evaluate
from .model import TCGRCNN
from .model.losses import PAIR_LOSSES
from .predict import Predictor

# the detector's losses (model/rpn.py, model/detection.py), then the pair branch's
LOSS_KEYS = ("rpn_objectness", "rpn_box", "box_class", "box_reg", *PAIR_LOSSES)
CSV_FIELDS = ("step", "loss", *LOSS_KEYS, "lr", "samples_per_s", "val_ats")


@dataclass
class TrainArgs:
    shards: Any
    out: Path
    variant: str = "tc-grcnn-sr"
    preset: str = "small"
    steps: int = 1000
    # the recipe measured on this project's CPUs (docs/model.md, Training); the paper's is SGD,
    # momentum 0.9, lr 1e-3 constant, no warm-up, which from scratch learned far slower
    batch_size: int = 4
    lr: float = 0.001
    optimizer: str = "adamw"  # "adamw" or "sgd" (momentum 0.9, the paper's)
    momentum: float = 0.9
    schedule: str = "cosine"  # "cosine" (to zero at --steps) or "constant" (the paper's)
    warmup: int = 200  # steps of linear warm-up (at most a tenth of the run's steps)
    detector_warmup: int = 0  # first steps that train the detector alone (the pair losses at 0)
    # the RPN's and box stage's own heads at this multiple of --lr, and the detector's losses at
    # this weight against the pair branch's (which dominate the shared trunk's gradient)
    detector_lr: float = 1.0
    detector_weight: float = 1.0
    # the pairs' size and family terms at this multiple of --lr: a refit on a run's frozen
    # outputs adds 5 points, but 3 and 10 times the lr in the run did not (docs/model.md)
    pair_lr: float = 1.0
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


def param_groups(model: TCGRCNN, detector_lr: float, pair_lr: float = 1.0) -> list[dict[str, Any]]:
    """The optimiser's groups: everything at --lr first, then (where their multiple is not 1)
    the detector's heads at `detector_lr` times it and the pairs' size and family terms at
    `pair_lr` times it (`lr_scale`, which `train_one_step` applies)."""
    faster: list[tuple[list[torch.nn.Module], float]] = []
    if detector_lr != 1.0:
        faster.append(([m for pair in model.detection_heads for m in pair], detector_lr))
    if pair_lr != 1.0:
        terms = [m for m in (model.pair_size, model.pair_family) if m is not None]
        if not terms:
            raise TrainError(f"--pair-lr {pair_lr}: the model has no size or family term")
        faster.append((terms, pair_lr))
    groups: list[dict[str, Any]] = []
    taken: set[int] = set()
    for modules, scale in faster:
        params = [p for m in modules for p in m.parameters()]
        taken |= {id(p) for p in params}
        groups.append({"params": params, "lr_scale": scale})
    rest = [p for p in model.parameters() if id(p) not in taken]
    return [{"params": rest}, *groups]


def make_optimizer(args: TrainArgs, params: Iterable[Any]) -> torch.optim.Optimizer:
    if args.optimizer == "sgd":
        return torch.optim.SGD(
            params, lr=args.lr, momentum=args.momentum, weight_decay=args.weight_decay
        )
    if args.optimizer == "adamw":
        return torch.optim.AdamW(params, lr=args.lr, weight_decay=args.weight_decay)
    raise TrainError(f"unknown optimizer {args.optimizer!r}; one of sgd, adamw")


def lr_factor(args: TrainArgs, step: int) -> float:
    """Multiplier of --lr at `step` (0-based): linear warm-up (at most a tenth of the steps, so
    a short run is not all warm-up), then constant or cosine."""
    warmup = min(args.warmup, args.steps // 10)
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    if args.schedule == "cosine":
        span = max(1, args.steps - warmup)
        return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warmup) / span)))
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
    """metrics.csv rows, appended across resumed runs (rank 0 only). A run resumed from step N
    drops the rows after N: a run stopped between checkpoints had logged steps it trains again."""

    def __init__(self, path: Path, resumed_step: int | None) -> None:
        self.path = path
        kept: list[dict[str, str]] = []
        if resumed_step is not None and path.exists():
            with open(path, newline="") as f:
                kept = [r for r in csv.DictReader(f) if int(r["step"]) <= resumed_step]
        with open(path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(CSV_FIELDS)
            writer.writerows([r.get(k) or "" for k in CSV_FIELDS] for r in kept)

    def write(self, row: dict[str, Any]) -> None:
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([_fmt(row.get(k)) for k in CSV_FIELDS])


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    return f"{v:.6g}" if isinstance(v, float) else str(v)


@dataclass
class Run:
    """What a run trains: the model (and `net`, its DDP wrapper or itself), the optimiser, and
    where the run stands; fresh from --seed, or restored from RUN/last.pt."""

    cfg: ModelConfig
    model: TCGRCNN
    net: torch.nn.Module
    optimizer: torch.optim.Optimizer
    step: int = 0
    data_state: DataState = field(default_factory=DataState)
    best: float = -1.0  # best validation ATS so far, -1 before any
    wall_before: float = 0.0  # training seconds of the earlier parts of a resumed run
    resumed: bool = False
    # each rank's random state at the checkpoint (box jitter, the crops' turns and the detector's
    # sampling draw from it), put back once the data loader has drawn its own seed
    rng_states: list[dict[str, torch.Tensor]] | None = None


# what --resume must be given as the run was: the optimiser's state and the schedule depend on them
RESUME_SAME = (
    "optimizer",
    "lr",
    "momentum",
    "schedule",
    "warmup",
    "weight_decay",
    "batch_size",
    "detector_lr",
    "pair_lr",
)


def read_resume(args: TrainArgs, last: Path, rank: int) -> dict[str, Any] | None:
    """The checkpoint --resume continues, None for a new run; another variant or preset is an
    error, not a silent restart."""
    if not args.resume:
        return None
    if not last.exists():
        if rank == 0:
            print(f"no {last} to resume from; starting a new run")
        return None
    ckpt = read_checkpoint(last)
    if ckpt["config"].variant != args.variant or ckpt["config"].preset != args.preset:
        raise CheckpointError(
            f"{last} is a {ckpt['config'].variant} / {ckpt['config'].preset} run; "
            f"cannot resume it as {args.variant} / {args.preset}"
        )
    before = ckpt.get("train_args") or {}
    # a run from before an argument existed was trained with its default
    defaults = {f.name: f.default for f in fields(TrainArgs)}
    was_run = {k: before.get(k, defaults[k]) for k in RESUME_SAME}
    changed = [k for k in RESUME_SAME if before and was_run[k] != getattr(args, k)]
    if changed:
        was = ", ".join(f"{k} {was_run[k]} (now {getattr(args, k)})" for k in changed)
        raise CheckpointError(
            f"{last} was trained with {was}; resume it with the same (the optimiser's state "
            "and the schedule belong to them), or start a new run elsewhere"
        )
    return ckpt


def build(
    args: TrainArgs, ckpt: dict[str, Any] | None, device: torch.device, world: int, local_rank: int
) -> Run:
    """The model and optimiser, seeded so that every rank starts from the same weights, with
    the state of `ckpt` loaded when resuming."""
    cfg = (
        ckpt["config"]
        if ckpt is not None
        else model_config(args.variant, args.preset, **args.model_overrides)
    )
    torch.manual_seed(args.seed)  # the same initial weights on every rank
    model = TCGRCNN(cfg).to(device)
    optimizer = make_optimizer(args, param_groups(model, args.detector_lr, args.pair_lr))
    run = Run(cfg, model, model, optimizer)
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        run.step = int(ckpt["step"])
        run.data_state = DataState.from_dict(ckpt.get("data_state", {}))
        run.best = float(ckpt.get("best_val_ats", -1.0))
        run.wall_before = float(ckpt.get("wall_s", 0.0))
        run.rng_states = ckpt.get("rng_states")
        run.resumed = True
    if world > 1:
        run.net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[local_rank] if device.type == "cuda" else None
        )
    return run


def train_one_step(run: Run, args: TrainArgs, batch: Batch) -> dict[str, float]:
    """Forward, backward and an optimiser step on one batch, at the lr of `run.step`; returns
    the step's losses (and their sum, "loss") and advances `run.step`."""
    result = run.net(batch.tool, batch.parts, batch.targets, views=batch.views)
    # in the detector warm-up the pair branch's losses count 0 (not left out: DDP wants every
    # parameter to get a gradient), so it learns nothing until the detector has begun to
    pair_weight = 0.0 if run.step < args.detector_warmup else 1.0
    loss = torch.stack(
        [
            v * (pair_weight if k in PAIR_LOSSES else args.detector_weight)
            for k, v in result.losses.items()
        ]
    ).sum()
    if not math.isfinite(float(loss.detach())):
        raise TrainError(f"loss is {float(loss)} at step {run.step + 1}; lower --lr")
    for group in run.optimizer.param_groups:
        group["lr"] = args.lr * lr_factor(args, run.step) * group.get("lr_scale", 1.0)
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if args.clip > 0:
        torch.nn.utils.clip_grad_norm_(run.model.parameters(), args.clip)
    run.optimizer.step()
    run.step += 1
    run.data_state.update(batch.meta)
    losses = {k: float(v.detach()) for k, v in result.losses.items()}
    losses["loss"] = float(loss.detach())
    return losses


def validate(
    run: Run, device: torch.device, samples: Iterable[Any], rank: int, world: int
) -> tuple[float | None, bool]:
    """(validation ATS, whether it beat the best so far): rank 0 evaluates, every rank learns
    the verdict, since all of them must take part in saving best.pt."""
    ats, improved = None, False
    if rank == 0:
        run.model.eval()
        ats = evaluate(Predictor(run.model, run.cfg, device), samples)["ats"]
        run.model.train()
        improved = ats is not None and ats > run.best
        run.best = max(run.best, ats) if ats is not None else run.best
    if world > 1:
        flag = [improved, run.best]
        torch.distributed.broadcast_object_list(flag, src=0)
        improved, run.best = flag
    return ats, improved


def random_state() -> dict[str, torch.Tensor]:
    """This process's torch random state (and its GPU's, on one), as a checkpoint keeps it."""
    state = {"cpu": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def restore_random_state(run: Run, rank: int, world: int) -> None:
    """Put back this rank's random state of the checkpoint resumed, so that a resumed run draws
    what the unbroken run would have (checkpoints from before have none; nor does a run resumed
    on another number of ranks, whose draws start anew)."""
    states = run.rng_states
    if not states:
        return
    if len(states) != world:
        if rank == 0:
            print(
                f"the checkpoint holds the random state of {len(states)} ranks, not {world}; "
                "the resumed run's random draws start anew"
            )
        return
    torch.set_rng_state(states[rank]["cpu"])
    if "cuda" in states[rank] and torch.cuda.is_available():
        torch.cuda.set_rng_state(states[rank]["cuda"])


class Checkpointer:
    """Saves the run as `--resume` reads it; the data-stream positions of all ranks are gathered
    into one file, so every rank must call `save` together (rank 0 writes)."""

    def __init__(self, run: Run, args: TrainArgs, rank: int, world: int, t_start: float) -> None:
        self.run, self.rank, self.world, self.t_start = run, rank, world, t_start
        self.train_args = {
            k: str(v) if isinstance(v, Path) else v
            for k, v in asdict(args).items()
            if k not in ("shards", "val")
        }

    def wall_s(self) -> float:
        """Training seconds of the whole run, summed over resumes."""
        return self.run.wall_before + time.perf_counter() - self.t_start

    def save(self, path: Path) -> None:
        run = self.run
        states, rngs = [run.data_state], [random_state()]
        if self.world > 1:
            gathered: list[Any] = [None] * self.world
            torch.distributed.all_gather_object(gathered, (run.data_state.to_dict(), rngs[0]))
            states = [DataState.from_dict(g[0]) for g in gathered]
            rngs = [g[1] for g in gathered]
        if self.rank != 0:
            return
        merged = DataState()
        for s in states:
            merged.merge(s)
        save_checkpoint(
            path,
            {
                "model_config": run.cfg.to_dict(),
                "model": run.model.state_dict(),
                "optimizer": run.optimizer.state_dict(),
                "step": run.step,
                "data_state": merged.to_dict(),
                "rng_states": rngs,
                "best_val_ats": run.best,
                "wall_s": self.wall_s(),
                "train_args": self.train_args,
            },
        )


class Meter:
    """Mean losses and samples/s since the last metrics.csv row."""

    def __init__(self) -> None:
        self.reset(time.perf_counter())

    def reset(self, now: float) -> None:
        self.sums: dict[str, float] = {}
        self.n, self.seen, self.since = 0, 0, now

    def add(self, losses: dict[str, float], samples: int) -> None:
        for k, v in losses.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.n += 1
        self.seen += samples

    def row(self) -> dict[str, Any]:
        """The means, and restart counting."""
        now = time.perf_counter()
        row: dict[str, Any] = {k: v / self.n for k, v in self.sums.items()}
        row["samples_per_s"] = self.seen / max(now - self.since, 1e-9)
        self.reset(now)
        return row


def make_loader(
    args: TrainArgs, run: Run, dataset: ShardDataset | None, device: torch.device
) -> DataLoader:
    """The shard stream of --shards (or `dataset`), continuing where `run` left it."""
    cfg = run.cfg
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
            families=cfg.families,
            holes_on_table=cfg.holes_on_table,
        )
    if dataset.holes_on_table != cfg.holes_on_table:
        raise TrainError(
            f"the dataset's holes_on_table is {dataset.holes_on_table}, the model's (trunk_input "
            f"{cfg.trunk_input!r}) {cfg.holes_on_table}: make the dataset with the model's"
        )
    dataset.resume(run.data_state)
    return DataLoader(
        dataset,
        batch_size=args.batch_size,
        collate_fn=collate,
        num_workers=args.workers,
        persistent_workers=False,
        pin_memory=device.type == "cuda",
    )


def finish(
    run: Run, checkpointer: Checkpointer, out: Path, rank: int, world: int
) -> dict[str, Any]:
    """The run's summary, with every rank's weight fingerprint; rank 0 writes it and the curves."""
    prints = [fingerprint(run.model)]
    if world > 1:
        prints = [None] * world  # type: ignore[list-item]
        torch.distributed.all_gather_object(prints, fingerprint(run.model))
    summary = {
        "variant": run.cfg.variant,
        "preset": run.cfg.preset,
        "steps": run.step,
        "world_size": world,
        "rank": rank,
        "best_val_ats": run.best if run.best >= 0 else None,
        "wall_s": round(checkpointer.wall_s(), 1),
        "rank_fingerprints": prints,
    }
    if rank == 0:
        (out / "train_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        write_curves(out / "metrics.csv", out / "curves.png")
    return summary


def train(
    args: TrainArgs,
    dataset: ShardDataset | None = None,
    val_samples: Callable[[], Iterable[Any]] | None = None,
) -> dict[str, Any]:
    """Train as `args` says; returns a summary (also written to RUN/train_summary.json).

    `dataset` and `val_samples` replace the shards named in `args` (tests use in-memory data).
    """
    if args.detector_warmup < 0:
        raise TrainError(f"--detector-warmup {args.detector_warmup}: a number of steps, >= 0")
    for name in ("detector_lr", "detector_weight", "pair_lr"):
        if not getattr(args, name) > 0:
            flag = "--" + name.replace("_", "-")
            raise TrainError(f"{flag} {getattr(args, name)}: a multiple, > 0")
    joined = torch.distributed.is_available() and torch.distributed.is_initialized()
    rank, world, local_rank = setup_distributed()
    device = pick_device(args.device, local_rank)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    last = out / "last.pt"

    t_start = time.perf_counter()
    run = build(args, read_resume(args, last, rank), device, world, local_rank)
    checkpointer = Checkpointer(run, args, rank, world, t_start)
    loader = make_loader(args, run, dataset, device)
    if val_samples is None and args.val is not None:
        from .evaluate import iter_samples

        val_paths = resolve(args.val, args.allow_incomplete)

        def val_samples() -> Iterable[Any]:
            return iter_samples(val_paths, args.val_samples)

    logger = Logger(out / "metrics.csv", run.step if run.resumed else None) if rank == 0 else None
    bar = None
    if rank == 0 and args.progress:
        from tqdm import tqdm

        bar = tqdm(total=args.steps, initial=run.step, desc=f"train {run.cfg.variant}", unit="step")

    meter = Meter()
    run.net.train()
    batches = iter(loader)  # draws the loader's seed from the random state: restore after it
    restore_random_state(run, rank, world)
    while run.step < args.steps:
        batch: Batch = next(batches).to(device)
        meter.add(train_one_step(run, args, batch), len(batch) * world)
        step = run.step

        val_ats = None
        if val_samples is not None and (step % args.val_every == 0 or step == args.steps):
            val_ats, improved = validate(run, device, val_samples(), rank, world)
            if improved:
                checkpointer.save(out / "best.pt")

        if step % args.log_every == 0 or step == args.steps or val_ats is not None:
            row = meter.row()
            row.update(step=step, lr=run.optimizer.param_groups[0]["lr"], val_ats=val_ats)
            if logger is not None:
                logger.write(row)
            if bar is not None:
                bar.set_postfix(loss=f"{row['loss']:.3f}", samples_s=f"{row['samples_per_s']:.1f}")
        if bar is not None:
            bar.update(1)
        if step % args.ckpt_every == 0 or step == args.steps:
            checkpointer.save(last)
    if bar is not None:
        bar.close()

    summary = finish(run, checkpointer, out, rank, world)
    if world > 1:
        torch.distributed.barrier()
        if not joined:  # a group someone else started is theirs to end
            torch.distributed.destroy_process_group()
    return summary
