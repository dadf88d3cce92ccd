"""Hand-made samples of blocks on a table, shaped like `tcgen` samples: for tests and benchmarks.

A tool is two blocks joined end to end (a handle and a head); the parts scene holds the same two
blocks, turned, among other blocks of other sizes. It is learnable for the reasons the real task
is: the right pair matches the tool's sizes and heights, which only the depth shows.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from tcgen import Camera, PairLabel, PartLabel, Pose, Sample, ToolLabel
from tcgen.sample import SCHEMA_VERSION

from .data import ShardDataset

# every part is a box about its pose: its three half turns map it onto itself
BLOCK_SYMMETRY = {
    "center": [0.0, 0.0, 0.0],
    "axis": None,
    "turns": [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
}


def _quat_z(angle: float) -> list[float]:
    """Rotation about the camera's z axis as (x, y, z, w), w >= 0."""
    q = [0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)]
    return q if q[3] >= 0 else [-c for c in q]


def _draw(depth: np.ndarray, mask: np.ndarray, box: list[int], height: float, mask_id: int) -> None:
    x1, y1, x2, y2 = box
    depth[y1:y2, x1:x2] -= height
    mask[y1:y2, x1:x2] = mask_id


def make_sample(
    seed: int, scene_index: int, size: tuple[int, int] = (160, 120), parts: tuple[int, int] = (3, 5)
) -> Sample:
    """One synthetic sample, the same for the same (seed, scene_index)."""
    rng = np.random.default_rng([seed, scene_index])
    w, h = size
    s = w / 160.0
    fx = 525.0 * w / 640.0
    K = [fx, 0.0, (w - 1) / 2, 0.0, fx, (h - 1) / 2, 0.0, 0.0, 1.0]
    table = float(rng.uniform(0.9, 1.1))
    camera = Camera(w, h, K, Pose([0.0, 0.0, table], [1.0, 0.0, 0.0, 0.0]))

    def block() -> tuple[int, int, float]:
        return (
            int(rng.integers(16, 36) * s),
            int(rng.integers(6, 12) * s),
            float(rng.uniform(0.01, 0.04)),
        )

    def xyz(u: float, v: float, z: float) -> list[float]:
        return [(u - K[2]) * z / fx, (v - K[5]) * z / fx, z]

    # tool: handle (horizontal) with the head standing across its right end (a T)
    hl, hw, hh = block()
    el, ew, eh = block()
    tool_depth = np.full((h, w), table, dtype=np.float64)
    tool_mask = np.zeros((h, w), dtype=np.uint8)
    x0 = int(rng.integers(4, max(5, w - hl - ew - 4)))
    y0 = int(rng.integers(el // 2 + 2, max(el // 2 + 3, h - el // 2 - 2)))
    handle_box = [x0, y0 - hw // 2, x0 + hl, y0 - hw // 2 + hw]
    head_box = [x0 + hl, y0 - el // 2, x0 + hl + ew, y0 - el // 2 + el]
    _draw(tool_depth, tool_mask, handle_box, hh, 1)
    _draw(tool_depth, tool_mask, head_box, eh, 1)
    joint_uv = [x0 + hl - 0.5, float(y0)]
    tool_box = [
        min(handle_box[0], head_box[0]),
        min(handle_box[1], head_box[1]),
        max(handle_box[2], head_box[2]),
        max(handle_box[3], head_box[3]),
    ]

    # parts: the handle and the head, each maybe turned by 90 degrees, among distractors
    n = int(rng.integers(parts[0], parts[1] + 1))
    specs: list[tuple[int, int, float, str]] = [(hl, hw, hh, "handle"), (el, ew, eh, "head")]
    while len(specs) < n:
        dl, dw, dh = block()
        if abs(dl - hl) + abs(dw - hw) > 5 * s and abs(dl - el) + abs(dw - ew) > 5 * s:
            specs.append((dl, dw, dh, "distractor"))
    order = rng.permutation(n)
    parts_depth = np.full((h, w), table, dtype=np.float64)
    parts_mask = np.zeros((h, w), dtype=np.uint8)
    cols = 3
    cell_w, cell_h = w // cols, h // math.ceil(6 / cols)
    cells = rng.permutation(cols * math.ceil(6 / cols))[:n]
    labels: list[PartLabel] = []
    attach: dict[str, tuple[list[float], list[float]]] = {}
    for slot, k in enumerate(order):
        length, width, height, role = specs[k]
        turned = bool(rng.integers(2))
        bw, bh = (width, length) if turned else (length, width)
        cx = (cells[slot] % cols) * cell_w + cell_w // 2
        cy = (cells[slot] // cols) * cell_h + cell_h // 2
        box = [cx - bw // 2, cy - bh // 2, cx - bw // 2 + bw, cy - bh // 2 + bh]
        box = [max(0, box[0]), max(0, box[1]), min(w, box[2]), min(h, box[3])]
        _draw(parts_depth, parts_mask, box, height, slot + 1)
        angle = math.pi / 2 if turned else 0.0
        # the handle meets the head at its right end (its bottom end when turned); the head at
        # the middle of its left side (top side when turned)
        if role == "handle":
            uv = (
                [(box[0] + box[2]) / 2 - 0.5, box[3] - 0.5]
                if turned
                else [box[2] - 0.5, (box[1] + box[3]) / 2 - 0.5]
            )
        else:
            uv = (
                [(box[0] + box[2]) / 2 - 0.5, box[1] + 0.0]
                if turned
                else [box[0] + 0.0, (box[1] + box[3]) / 2 - 0.5]
            )
        if role != "distractor":
            attach[role] = (uv, _quat_z(-angle))
        centre = xyz((box[0] + box[2]) / 2, (box[1] + box[3]) / 2, table - height / 2)
        labels.append(
            PartLabel(
                index=slot,
                family="block",
                source="cut" if role != "distractor" else "distractor",
                box=box,
                mask_id=slot + 1,
                pose=Pose(centre, _quat_z(angle)),
                visible_fraction=1.0,
                symmetry=BLOCK_SYMMETRY,
            )
        )
    roles = {int(np.where(order == k)[0][0]): specs[k][3] for k in range(n)}
    pairs: list[PairLabel] = []
    for i in range(n):
        for j in range(i + 1, n):
            if {roles[i], roles[j]} == {"handle", "head"}:
                a, b = attach[roles[i]], attach[roles[j]]
                z = table - 0.01
                pairs.append(
                    PairLabel(
                        [i, j],
                        0.9,
                        True,
                        attach_xyz=[xyz(*a[0], z), xyz(*b[0], z)],
                        attach_uv=[a[0], b[0]],
                        quaternions=[a[1], b[1]],
                    )
                )
            else:
                pairs.append(PairLabel([i, j], 0.0, False))
    noise = rng.normal(0.0, 0.001, (2, h, w))
    return Sample(
        job_seed=seed,
        scene_index=scene_index,
        camera=camera,
        noise={"model": "gaussian", "sigma": 0.001},
        tool=ToolLabel(
            "block_t",
            "synthetic",
            tool_box,
            1,
            Pose(xyz(*joint_uv, table), [0.0, 0.0, 0.0, 1.0]),
            1.0,
            xyz(*joint_uv, table - 0.01),
            joint_uv,
        ),
        parts=labels,
        pairs=pairs,
        tool_depth=np.round((tool_depth + noise[0]) * 1000).astype(np.uint16),
        tool_mask=tool_mask,
        parts_depth=np.round((parts_depth + noise[1]) * 1000).astype(np.uint16),
        parts_mask=parts_mask,
        generator="tcmodel.synthetic",
    )


class MemoryReader:
    """A shard reader over samples in memory, with `tcgen.shards.ShardReader`'s interface."""

    def __init__(self, samples: list[Sample], metadata: dict | None = None) -> None:
        self._by_index = {s.scene_index: s for s in samples}
        self.scene_indices = [s.scene_index for s in samples]
        self.metadata = metadata or {
            "schema_version": SCHEMA_VERSION,
            "config": {},
            "seed": samples[0].job_seed,
        }

    def __len__(self) -> int:
        return len(self.scene_indices)

    def __iter__(self):  # type: ignore[no-untyped-def]
        return (self._by_index[i] for i in self.scene_indices)

    def __getitem__(self, scene_index: int) -> Sample:
        return self._by_index[scene_index]


def memory_dataset(
    samples: list[Sample],
    input_size: tuple[int, int],
    depth_scale: float,
    holes_on_table: bool = False,
) -> ShardDataset:
    """A training stream over `samples` held in memory, read as from a shard: what the overfit
    test and its benchmark train on."""
    reader = MemoryReader(samples)
    return ShardDataset(
        None,
        input_size,
        depth_scale,
        buffer=16,
        seed=0,
        reader=lambda _: reader,
        paths=[Path("memory")],
        holes_on_table=holes_on_table,
    )
