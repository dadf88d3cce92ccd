"""Samples -> model inputs and targets, and a streaming dataset over `tcgen` shards.

The stream is split across DDP ranks and DataLoader workers ("consumers") by contiguous ranges of
a per-epoch shard order, so each consumer reads few shards nearly in order; a seeded shuffle
buffer mixes within a range. The order of every epoch is a pure function of (seed, epoch,
consumer), so resuming is replaying the order and skipping what was already consumed.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial.transform import Rotation
from tcgen import Sample
from tcgen.sample import READABLE_VERSIONS, SCHEMA_VERSION
from torch.utils.data import IterableDataset, get_worker_info

from .config import FAMILY_NAMES
from .model.families import UNKNOWN
from .model.table import Views
from .model.transform import (
    INPUT_RANGE,
    fill_holes_on_table,
    prepare_depth,
    scale_boxes,
    scale_intrinsics,
    scale_points,
)
from .symmetry import Symmetry, label_equivalents, tool_turns


class Reader(Protocol):
    """What the dataset needs of `tcgen.shards.ShardReader`."""

    scene_indices: Sequence[int]
    metadata: dict[str, Any]

    def __getitem__(self, scene_index: int) -> Sample: ...

    def __iter__(self) -> Iterator[Sample]: ...


class DataError(ValueError):
    """Shards that cannot be trained or evaluated on; the message says which and why."""


def resolve(spec: str | Path | Sequence[str | Path], allow_incomplete: bool = False) -> list[Path]:
    """Shard files of a glob, a directory, a file or a list, through tcgen's reader. A job that
    is not complete is refused (tcgen's IncompleteJobError, listed and expected counts) unless
    `allow_incomplete`, and then a warning on stderr says how much of it there is."""
    from tcgen.shards import resolve_shards

    def note(message: str) -> None:
        print(f"tcmodel: warning: {message}", file=sys.stderr)

    try:
        return list(resolve_shards(spec, allow_incomplete=allow_incomplete, note=note))
    except FileNotFoundError as e:
        raise DataError(f"no shards found for {spec!s}: {e}") from None


def open_reader(path: Path) -> Reader:
    """tcgen's reader, with a broken or wrong-schema shard turned into a DataError."""
    from tcgen.shards import ShardError, ShardReader

    try:
        return ShardReader(path)
    except ShardError as e:
        raise DataError(f"cannot read shard {path}: {e}") from None


# --------------------------------------------------------------------------------- encoding


@dataclass
class Augment:
    """Optional depth augmentation: extra Gaussian noise (metres) and a zoom about the centre.

    Each image draws its own zoom; `encode` moves each image's labels with that image's zoom.
    """

    noise: float = 0.002
    zoom: float = 0.1  # scale drawn from [1 - zoom, 1 + zoom]

    def __call__(
        self,
        x: torch.Tensor,
        rng: np.random.Generator,
        depth_scale: float,
        table: float | None = None,
    ) -> tuple[torch.Tensor, float]:
        """(1, h, w) prepared image -> (the augmented image, the zoom it was given: 1.0 for none).
        `table` as in `zoom`."""
        if self.noise > 0:
            noise = torch.from_numpy(
                rng.normal(0, self.noise / depth_scale, x.shape).astype(np.float32)
            )
            x = x + noise * (x != 0)
        s = 1.0
        if self.zoom > 0:
            s = float(rng.uniform(1 - self.zoom, 1 + self.zoom))
            x = zoom(x, s, None if table is None else (table, depth_scale))
        return x, s


def zoom_boxes(boxes: torch.Tensor, s: float, size: tuple[int, int]) -> torch.Tensor:
    """(n, 4) boxes of an image `zoom`ed by s (size (w, h)), clipped to the image."""
    w, h = size
    c = boxes.new_tensor([w / 2, h / 2])
    b = ((boxes.view(-1, 2, 2) - c) * s + c).view(-1, 4)
    return torch.stack(
        [b[:, 0].clamp(0, w), b[:, 1].clamp(0, h), b[:, 2].clamp(0, w), b[:, 3].clamp(0, h)], 1
    )


def zoom_points(uv: torch.Tensor, s: float, size: tuple[int, int]) -> torch.Tensor:
    """(..., 2) pixel centres of an image `zoom`ed by s (size (w, h))."""
    w, h = size
    c = uv.new_tensor([w / 2, h / 2])
    return (uv + 0.5 - c) * s + c - 0.5


def zoom_intrinsics(K: torch.Tensor, s: float, size: tuple[int, int]) -> torch.Tensor:
    """The 3x3 K of an image `zoom`ed by s (size (w, h)): `zoom_points` of the projection."""
    w, h = size
    k = K.clone()
    k[0, 0], k[0, 2] = K[0, 0] * s, (K[0, 2] + 0.5 - w / 2) * s + w / 2 - 0.5
    k[1, 1], k[1, 2] = K[1, 1] * s, (K[1, 2] + 0.5 - h / 2) * s + h / 2 - 0.5
    return k


def zoom(x: torch.Tensor, s: float, table: tuple[float, float] | None = None) -> torch.Tensor:
    """(1, h, w) prepared image zoomed by s about the centre, same size. A zoom out's border is
    padded at the median's level (0), or given `table` = (the image's median depth in metres,
    depth_scale) on the table plane fitted to the zoomed image (`fill_holes_on_table`), as holes
    are for a model whose trunk reads heights above that plane: at the median's level the
    border of a tilted table's image would read as a step of centimetres there."""
    _, h, w = x.shape
    theta = torch.tensor([[[1 / s, 0, 0], [0, 1 / s, 0]]], dtype=x.dtype)
    grid = F.affine_grid(theta, [1, 1, h, w], align_corners=False)

    def sample(image: torch.Tensor) -> torch.Tensor:
        return F.grid_sample(
            image[None], grid, mode="bilinear", padding_mode="zeros", align_corners=False
        )[0]

    out = sample(x)
    if table is None or s >= 1:
        return out
    median, depth_scale = table
    inside = sample(torch.ones_like(x))[0] > 1 - 1e-4  # not blended with the padding
    depth = median - out[0] * depth_scale
    filled = fill_holes_on_table(depth, inside & (depth > 0))
    heights = ((median - filled) / depth_scale).clamp(*INPUT_RANGE)
    return torch.where(inside, out[0], heights)[None]


def encode(
    sample: Sample,
    input_size: tuple[int, int],
    depth_scale: float,
    augment: Augment | None = None,
    rng: np.random.Generator | None = None,
    shuffle_parts: bool = False,
    families: Sequence[str] = FAMILY_NAMES,
    holes_on_table: bool = False,
) -> dict[str, Any]:
    """One sample -> {"tool", "parts": (1, h, w) inputs, "target": labels in input pixels, "meta"}.

    `shuffle_parts` lists the parts in a random order (from `rng`): at evaluation they come in the
    RPN's score order, so the pair branch must not learn anything from the order of the labels.

    Pair labels are reordered to the model's pair order: (0,1), (0,2), ..., (1,2), ...
    Each object's family is its index in `families` (the model's), `UNKNOWN` if not there.
    `holes_on_table` as in `prepare_depth` (the model's `ModelConfig.holes_on_table`).
    """
    tool, (sx, sy), tool_table = prepare_depth(
        sample.tool_depth, input_size, depth_scale, holes_on_table
    )
    parts_image, _, parts_table = prepare_depth(
        sample.parts_depth, input_size, depth_scale, holes_on_table
    )
    K = scale_intrinsics(sample.camera.intrinsics, sx, sy)
    views = {
        "tool_K": K,
        "parts_K": K.clone(),
        "tool_table": torch.tensor(tool_table),
        "parts_table": torch.tensor(parts_table),
    }
    n = len(sample.parts)
    if n < 2:
        raise DataError(f"sample {sample.scene_index} has {n} parts; a pair needs two")
    rng = rng if rng is not None else np.random.default_rng()
    parts = [sample.parts[k] for k in (rng.permutation(n) if shuffle_parts else range(n))]
    index = {p.index: k for k, p in enumerate(parts)}
    by_pair = {tuple(sorted(index[i] for i in p.parts)): p for p in sample.pairs}
    order = [(i, j) for i in range(n) for j in range(i + 1, n)]
    missing = [ij for ij in order if ij not in by_pair]
    if missing:
        raise DataError(f"sample {sample.scene_index} lacks pair labels for {missing}")
    labels = [by_pair[ij] for ij in order]
    targets = [k for k, p in enumerate(labels) if p.target]
    if len(targets) != 1:
        raise DataError(f"sample {sample.scene_index} has {len(targets)} target pairs, not one")

    uv = torch.zeros((len(order), 2, 2))
    q = torch.zeros((len(order), 2, 4))
    q[..., 3] = 1.0
    geometry = torch.zeros(len(order), dtype=torch.bool)
    equivalents: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    for k, ((i, _), p) in enumerate(zip(order, labels, strict=True)):
        if p.fitness > 0 and p.attach_uv is not None and p.quaternions is not None:
            # labels list the geometry in the order of p.parts; the model's order is (i, j)
            flip = index[p.parts[0]] != i
            a_uv, a_q = list(p.attach_uv), list(p.quaternions)
            equivalents[k] = label_equivalents(sample, p)
            if flip:
                a_uv, a_q, equivalents[k] = a_uv[::-1], a_q[::-1], equivalents[k][::-1]
            uv[k] = torch.tensor(a_uv, dtype=torch.float32)
            q[k] = torch.tensor(a_q, dtype=torch.float32)
            geometry[k] = True
    equiv_uv, equiv_q, equiv_xyz, equiv_valid = pad_equivalents(equivalents, len(order))
    obj_uv, obj_q, obj_xyz, obj_valid = object_equivalents(
        equiv_uv, equiv_q, equiv_xyz, equiv_valid, order, n, sample.tool.pose.orientation
    )
    target = {
        "tool_box": scale_boxes(torch.tensor([sample.tool.box], dtype=torch.float32), sx, sy),
        "part_boxes": scale_boxes(
            torch.tensor([p.box for p in parts], dtype=torch.float32), sx, sy
        ),
        "fitness": torch.tensor([p.fitness for p in labels], dtype=torch.float32),
        "target": torch.tensor(targets[0]),
        "attach_uv": scale_points(uv, sx, sy),
        "quaternions": q,
        "geometry": geometry,
        # the labels that build the same tool (tcmodel.symmetry), the label first
        "equiv_uv": scale_points(equiv_uv, sx, sy),
        "equiv_q": equiv_q,
        "equiv_valid": equiv_valid,
        # the same per object, for the geometry branch: each part's R_k (not R_tool R_k^T)
        "obj_uv": scale_points(obj_uv, sx, sy),
        "obj_q": obj_q,
        "obj_xyz": obj_xyz,  # camera frame, metres: what the table-frame branch regresses
        "obj_valid": obj_valid,
        "tool_q": torch.tensor(sample.tool.pose.orientation, dtype=torch.float32),
        "tool_family": family_index([sample.tool.family], families)[0],
        "part_families": family_index([p.family for p in parts], families),
        "tool_turns": torch.tensor(
            tool_turns(sample.tool.pose.orientation, Symmetry.parse(sample.tool.symmetry)),
            dtype=torch.float32,
        ),
    }
    if augment is not None:  # each image's labels follow that image's own zoom
        size = (int(tool.shape[-1]), int(tool.shape[-2]))
        tool, s_tool = augment(tool, rng, depth_scale, tool_table if holes_on_table else None)
        parts_image, s_parts = augment(
            parts_image, rng, depth_scale, parts_table if holes_on_table else None
        )
        target["tool_box"] = zoom_boxes(target["tool_box"], s_tool, size)
        target["part_boxes"] = zoom_boxes(target["part_boxes"], s_parts, size)
        target["attach_uv"] = zoom_points(target["attach_uv"], s_parts, size)
        target["equiv_uv"] = zoom_points(target["equiv_uv"], s_parts, size)
        target["obj_uv"] = zoom_points(target["obj_uv"], s_parts, size)
        views["tool_K"] = zoom_intrinsics(views["tool_K"], s_tool, size)
        views["parts_K"] = zoom_intrinsics(views["parts_K"], s_parts, size)
    meta = {
        "job_seed": sample.job_seed,
        "scene_index": sample.scene_index,
        "scale": (sx, sy),
        "native_size": (sample.camera.width, sample.camera.height),
    }
    return {"tool": tool, "parts": parts_image, "target": target, "views": views, "meta": meta}


def family_index(names: Sequence[str], families: Sequence[str]) -> torch.Tensor:
    """Each name's index in `families`, `UNKNOWN` (no family loss) where it is not one."""
    index = {f: k for k, f in enumerate(families)}
    return torch.tensor([index.get(n, UNKNOWN) for n in names], dtype=torch.long)


def pad_equivalents(
    equivalents: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]], pairs: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-pair, per-part equivalents (pixels, quaternions, points) -> (P, 2, E, 2),
    (P, 2, E, 4), (P, 2, E, 3) and the (P, 2, E) mask of the real ones, E the most any part has
    (at least 1)."""
    e = max([len(q) for parts in equivalents.values() for _, q, _ in parts], default=1)
    uv = torch.zeros((pairs, 2, e, 2))
    q = torch.zeros((pairs, 2, e, 4))
    q[..., 3] = 1.0
    xyz = torch.zeros((pairs, 2, e, 3))
    valid = torch.zeros((pairs, 2, e), dtype=torch.bool)
    for k, parts in equivalents.items():
        for m, (p_uv, p_q, p_xyz) in enumerate(parts):
            uv[k, m, : len(p_uv)] = torch.from_numpy(p_uv.astype(np.float32))
            q[k, m, : len(p_q)] = torch.from_numpy(p_q.astype(np.float32))
            xyz[k, m, : len(p_xyz)] = torch.from_numpy(p_xyz.astype(np.float32))
            valid[k, m, : len(p_q)] = True
    return uv, q, xyz, valid


def object_equivalents(
    equiv_uv: torch.Tensor,
    equiv_q: torch.Tensor,
    equiv_xyz: torch.Tensor,
    equiv_valid: torch.Tensor,
    order: Sequence[tuple[int, int]],
    parts: int,
    tool_orientation: Sequence[float],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each part's equivalent labels on its own: (n, E, 2) attach pixels, (n, E, 4) orientations
    R_k' = q'^T R_tool, (n, E, 3) attach points, (n, E) mask (all False for a part in no pair
    with geometry).

    A part's labels are the same in every pair it is in (its attach point is its own frame's
    origin, its pair rotation R_tool R_k^T), so they are read from the first pair that has it.
    """
    e = equiv_q.shape[2]
    uv = torch.zeros((parts, e, 2))
    q = torch.zeros((parts, e, 4))
    q[..., 3] = 1.0
    xyz = torch.zeros((parts, e, 3))
    valid = torch.zeros((parts, e), dtype=torch.bool)
    tool = Rotation.from_quat(np.asarray(tool_orientation, dtype=np.float64))
    for k, pair in enumerate(order):
        for m, part in enumerate(pair):
            if bool(valid[part].any()) or not bool(equiv_valid[k, m].any()):
                continue
            v = equiv_valid[k, m]
            pair_q = Rotation.from_quat(equiv_q[k, m][v].double().numpy())
            q[part, : int(v.sum())] = torch.from_numpy((pair_q.inv() * tool).as_quat()).float()
            uv[part] = equiv_uv[k, m]
            xyz[part] = equiv_xyz[k, m]
            valid[part] = v
    return uv, q, xyz, valid


@dataclass
class Batch:
    tool: torch.Tensor  # (B, 1, h, w)
    parts: torch.Tensor
    targets: list[dict[str, torch.Tensor]]
    views: Views
    meta: list[dict[str, Any]]
    samples: list[Sample] = field(default_factory=list)  # only when the dataset keeps them

    def to(self, device: torch.device | str) -> Batch:
        return Batch(
            self.tool.to(device),
            self.parts.to(device),
            [{k: v.to(device) for k, v in t.items()} for t in self.targets],
            self.views.to(device),
            self.meta,
            self.samples,
        )

    def __len__(self) -> int:
        return self.tool.shape[0]


def collate(items: list[dict[str, Any]]) -> Batch:
    return Batch(
        tool=torch.stack([it["tool"] for it in items]),
        parts=torch.stack([it["parts"] for it in items]),
        targets=[it["target"] for it in items],
        views=Views.stack([it["views"] for it in items]),
        meta=[it["meta"] for it in items],
        samples=[it["sample"] for it in items if "sample" in it],
    )


# --------------------------------------------------------------------------------- streaming


def epoch_order(
    sizes: Sequence[int],
    consumers: int,
    consumer: int,
    seed: int,
    epoch: int,
    shuffle: bool,
    buffer: int,
) -> list[tuple[int, int]]:
    """(shard, position-in-shard) in the order `consumer` yields them in `epoch`.

    Every item of the epoch goes to exactly one consumer; consumers get equal shares (+-1).
    """
    rng = np.random.default_rng([seed, epoch])
    shard_order = rng.permutation(len(sizes)) if shuffle else np.arange(len(sizes))
    items = [(int(s), k) for s in shard_order for k in range(sizes[s])]
    lo = len(items) * consumer // consumers
    hi = len(items) * (consumer + 1) // consumers
    mine = items[lo:hi]
    if not shuffle or buffer <= 1:
        return mine
    rng = np.random.default_rng([seed, epoch, consumer])
    out: list[tuple[int, int]] = []
    pool: list[tuple[int, int]] = []
    for it in mine:
        pool.append(it)
        if len(pool) >= buffer:
            out.append(pool.pop(int(rng.integers(len(pool)))))
    while pool:
        out.append(pool.pop(int(rng.integers(len(pool)))))
    return out


def distributed_rank() -> tuple[int, int]:
    """(rank, world size) of this process; (0, 1) outside torch.distributed."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


class ShardDataset(IterableDataset):
    """Streams encoded samples from shards; `epochs=None` streams forever (for training).

    Each yielded item carries `meta["stream"] = (consumer, epoch, position)`; feed the items a
    training loop consumed to `DataState.update`, and a `DataState` to `resume`, to continue
    exactly where it stopped (same seed, ranks and workers).
    """

    def __init__(
        self,
        shards: str | Path | Sequence[str | Path],
        input_size: tuple[int, int],
        depth_scale: float = 0.05,
        *,
        shuffle: bool = True,
        buffer: int = 64,
        seed: int = 0,
        epochs: int | None = None,
        augment: Augment | None = None,
        keep_sample: bool = False,
        rank: int | None = None,
        world_size: int | None = None,
        reader: Callable[[Path], Reader] = open_reader,
        paths: Sequence[Path] | None = None,
        families: Sequence[str] = FAMILY_NAMES,
        holes_on_table: bool = False,
    ) -> None:
        super().__init__()
        self.paths = list(paths) if paths is not None else resolve(shards)
        if not self.paths:
            raise DataError(f"no shards found for {shards!s}")
        self.reader = reader
        readers = [reader(p) for p in self.paths]
        self.scenes = [list(r.scene_indices) for r in readers]
        self.metadata = [dict(r.metadata) for r in readers]
        for p, m in zip(self.paths, self.metadata, strict=True):
            version = int(m.get("schema_version", SCHEMA_VERSION))
            if version not in READABLE_VERSIONS:
                raise DataError(
                    f"shard {p} has schema_version {version}; tcmodel reads versions "
                    f"{', '.join(map(str, READABLE_VERSIONS))}"
                )
        self.input_size = tuple(input_size)
        self.depth_scale = depth_scale
        self.shuffle, self.buffer, self.seed, self.epochs = shuffle, buffer, seed, epochs
        self.augment, self.keep_sample, self.families = augment, keep_sample, families
        self.holes_on_table = holes_on_table
        r, w = distributed_rank()
        self.rank = r if rank is None else rank
        self.world_size = w if world_size is None else world_size
        self.start: dict[int, tuple[int, int]] = {}  # consumer -> (epoch, position)

    def __len__(self) -> int:
        """Samples in one epoch, all consumers together."""
        return sum(len(s) for s in self.scenes)

    def resume(self, state: DataState) -> None:
        """Continue each consumer from the (epoch, position) recorded in `state`."""
        self.start = dict(state.positions)

    def _consumer(self) -> tuple[int, int]:
        info = get_worker_info()
        workers, worker = (info.num_workers, info.id) if info is not None else (1, 0)
        return self.rank * workers + worker, self.world_size * workers

    def __iter__(self) -> Iterator[dict[str, Any]]:
        consumer, consumers = self._consumer()
        if len(self) < consumers:
            raise DataError(
                f"{len(self)} samples cannot feed {consumers} consumers (ranks x workers)"
            )
        sizes = [len(s) for s in self.scenes]
        readers: dict[int, Reader] = {}
        epoch, skip = self.start.get(consumer, (0, 0))
        while self.epochs is None or epoch < self.epochs:
            order = epoch_order(
                sizes, consumers, consumer, self.seed, epoch, self.shuffle, self.buffer
            )
            for pos in range(skip, len(order)):
                shard, k = order[pos]
                if shard not in readers:
                    readers[shard] = self.reader(self.paths[shard])
                sample = readers[shard][self.scenes[shard][k]]
                rng = np.random.default_rng([self.seed, epoch, consumer, pos])
                item = encode(
                    sample,
                    self.input_size,
                    self.depth_scale,
                    self.augment,
                    rng,
                    self.shuffle,
                    self.families,
                    self.holes_on_table,
                )
                item["meta"]["stream"] = (consumer, epoch, pos)
                item["meta"]["shard"] = str(self.paths[shard])
                if self.keep_sample:
                    item["sample"] = sample
                yield item
            epoch, skip = epoch + 1, 0


@dataclass
class DataState:
    """Where each consumer of a stream has got to: consumer -> (epoch, next position)."""

    positions: dict[int, tuple[int, int]] = field(default_factory=dict)

    def update(self, meta: Sequence[dict[str, Any]]) -> None:
        for m in meta:
            consumer, epoch, pos = m["stream"]
            if (epoch, pos + 1) > self.positions.get(consumer, (-1, -1)):
                self.positions[consumer] = (epoch, pos + 1)

    def merge(self, other: DataState) -> None:
        for c, p in other.positions.items():
            if p > self.positions.get(c, (-1, -1)):
                self.positions[c] = p

    def to_dict(self) -> dict[str, list[int]]:
        return {str(c): list(p) for c, p in sorted(self.positions.items())}

    @classmethod
    def from_dict(cls, d: dict[str, Sequence[int]]) -> DataState:
        return cls({int(c): (int(p[0]), int(p[1])) for c, p in d.items()})
