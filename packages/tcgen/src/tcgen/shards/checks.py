"""Label invariants of a sample (DESIGN.md "Interfaces"): what `tcgen inspect` enforces, so a
generator bug is caught where the data is made rather than in a training run."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..sample import READABLE_VERSIONS, Sample, Symmetry

TOL = 1e-6


def _unit_quat(q: list[float] | None) -> bool:
    return (
        q is not None
        and len(q) == 4
        and abs(math.sqrt(sum(v * v for v in q)) - 1) < 1e-3
        and q[3] >= -TOL
    )


def _box_ok(box: list[int], w: int, h: int) -> bool:
    x1, y1, x2, y2 = box
    return 0 <= x1 <= x2 <= w and 0 <= y1 <= y2 <= h


def _symmetry_problems(sym: Symmetry | None) -> list[str]:
    if sym is None:
        return ["missing"]
    p = []
    axis = sym["axis"]
    if axis is not None and abs(math.sqrt(sum(v * v for v in axis)) - 1) > 1e-3:
        p.append(f"axis {axis} is not a unit vector")
    if not all(_unit_quat(q) for q in sym["turns"]):
        p.append("turns are not unit quaternions with w >= 0")
    return p


def check_sample(s: Sample, metadata: dict[str, Any] | None = None) -> list[str]:
    """Problems with one sample's labels and images; empty if it is sound."""
    p: list[str] = []
    w, h = s.camera.width, s.camera.height
    if s.schema_version not in READABLE_VERSIONS:
        p.append(f"schema_version {s.schema_version}")
    if s.schema_version >= 2:
        if s.framing is None:
            p.append("no framing")
        for name, sym in [("tool", s.tool.symmetry)] + [
            (f"part {q.index}", q.symmetry) for q in s.parts
        ]:
            p += [f"{name} symmetry: {problem}" for problem in _symmetry_problems(sym)]
    for name, arr in s.images().items():
        want = np.uint16 if name.endswith("depth") else np.uint8
        if arr.shape != (h, w) or arr.dtype != want:
            p.append(f"{name} is {arr.dtype} {arr.shape}, camera is {w}x{h}")
    if metadata is not None:
        if s.job_seed != metadata.get("seed"):
            p.append(f"job_seed {s.job_seed} but the shard's seed is {metadata.get('seed')}")
        cfg = metadata.get("config") or {}
        lo, hi = cfg.get("parts", [0, 99])
        if not lo <= len(s.parts) <= hi:
            p.append(f"{len(s.parts)} parts, config asks {lo}-{hi}")
    if len(s.camera.K) != 9 or not _unit_quat(s.camera.pose_world.orientation):
        p.append("camera K or pose is malformed")
    if not _box_ok(s.tool.box, w, h):
        p.append(f"tool box {s.tool.box} outside the image")
    if not _unit_quat(s.tool.pose.orientation):
        p.append("tool orientation is not a unit quaternion with w >= 0")
    k = len(s.parts)
    if [q.index for q in s.parts] != list(range(k)):
        p.append("part indices are not 0..K-1 in order")
    for q in s.parts:
        if not _box_ok(q.box, w, h):
            p.append(f"part {q.index} box {q.box} outside the image")
        if not _unit_quat(q.pose.orientation):
            p.append(f"part {q.index} orientation is not a unit quaternion with w >= 0")
        if not -TOL <= q.visible_fraction <= 1 + TOL:
            p.append(f"part {q.index} visible_fraction {q.visible_fraction}")
    ids = {q.mask_id for q in s.parts}
    if len(ids) != k or 0 in ids:
        p.append("part mask ids are not distinct and non-zero")
    extra = set(np.unique(s.parts_mask).tolist()) - ids - {0}
    if extra:
        p.append(f"parts mask has ids {sorted(extra)} that no part owns")
    expected = [[i, j] for i in range(k) for j in range(i + 1, k)]
    if sorted(pr.parts for pr in s.pairs) != expected:
        p.append(f"pairs are not every i < j once ({len(s.pairs)} for {k} parts)")
    targets = [pr for pr in s.pairs if pr.target]
    if len(targets) != 1:
        p.append(f"{len(targets)} target pairs, expected exactly 1")
    for pr in s.pairs:
        if not -TOL <= pr.fitness <= 1 + TOL:
            p.append(f"pair {pr.parts} fitness {pr.fitness} outside [0, 1]")
        geo = (pr.attach_xyz, pr.attach_uv, pr.quaternions)
        if pr.fitness == 0 and any(g is not None for g in geo):
            p.append(f"pair {pr.parts} has fitness 0 but geometry")
        if pr.fitness > 0:
            if any(g is None or len(g) != 2 for g in geo):
                p.append(f"pair {pr.parts} has fitness {pr.fitness} but no geometry")
            elif not all(_unit_quat(q) for q in pr.quaternions or []):
                p.append(f"pair {pr.parts} quaternions are not unit with w >= 0")
    if len(targets) == 1:
        t = targets[0]
        others = [pr.fitness for pr in s.pairs if not pr.target]
        if t.fitness <= 0:
            p.append("target pair has fitness 0")
        elif others and t.fitness < max(others) - TOL:
            p.append(f"target fitness {t.fitness} is not the highest ({max(others)})")
        elif others and metadata is not None:
            margin = float((metadata.get("config") or {}).get("margin", 0.0))
            if t.fitness - max(others) < margin - TOL:
                p.append(
                    f"target leads the runner-up by {t.fitness - max(others):.4f} < margin {margin}"
                )
        if metadata is not None:
            floor = float((metadata.get("config") or {}).get("min_fitness", 0.0))
            if t.fitness < floor - TOL:
                p.append(f"target fitness {t.fitness:.4f} is under min_fitness {floor}")
    return p
