"""A synthetic stand-in for `tcgen.generate.generate_sample`: fast, no physics or OpenGL.

Its labels keep every invariant `tcgen inspect` checks and its images have the real dtypes,
so the shard machinery (and readers in other packages) can be tested in milliseconds. The
pictures are rectangles on a noisy plane, not tools.
"""

from __future__ import annotations

import numpy as np

from ..config import CAMERA_PRESETS, GeneratorConfig
from ..sample import Camera, PairLabel, PartLabel, Pose, Sample, ToolLabel
from ..version import __version__

FAMILIES = ("hammer", "axe", "spatula", "rake", "wrench", "knife")
SOURCES = ("cut", "substitute", "rescaled", "second_cut", "distractor")

# a round rod along z that also turns end for end, and an object with no symmetry
ROD = {"center": [0.0, 0.0, 0.0], "axis": [0.0, 0.0, 1.0], "turns": [[1.0, 0.0, 0.0, 0.0]]}
ASYMMETRIC = {"center": [0.0, 0.0, 0.0], "axis": None, "turns": []}


def _pose(rng: np.random.Generator) -> Pose:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    q = q if q[3] >= 0 else -q
    return Pose(
        position=[float(v) for v in rng.uniform(-0.2, 0.2, 2)] + [float(rng.uniform(0.6, 1.0))],
        orientation=[float(v) for v in q],
    )


def _scene(
    rng: np.random.Generator, w: int, h: int, n: int
) -> tuple[np.ndarray, np.ndarray, list[list[int]]]:
    yy, xx = np.mgrid[0:h, 0:w]
    plane = 900.0 + 0.05 * xx + 0.1 * yy
    depth = plane.copy()
    mask = np.zeros((h, w), np.uint8)
    boxes = []
    for i in range(n):
        bw, bh = int(rng.integers(w // 10, w // 4)), int(rng.integers(h // 10, h // 4))
        x1, y1 = int(rng.integers(0, w - bw)), int(rng.integers(0, h - bh))
        depth[y1 : y1 + bh, x1 : x1 + bw] -= rng.uniform(20, 80)
        mask[y1 : y1 + bh, x1 : x1 + bw] = i + 1
        boxes.append([x1, y1, x1 + bw, y1 + bh])
    depth += rng.normal(0.0, 1.5, size=depth.shape)
    depth = np.round(depth / 2.0) * 2.0  # coarse quantisation, like disparity steps
    depth[rng.random(depth.shape) < 0.01] = 0  # holes
    return depth.astype(np.uint16), mask, boxes


def fake_sample(config: GeneratorConfig, job_seed: int, scene_index: int) -> Sample:
    """A deterministic synthetic sample for (job_seed, scene_index)."""
    rng = np.random.default_rng([job_seed, scene_index])
    w, h = config.size
    preset = CAMERA_PRESETS[config.camera]
    sx, sy = w / preset["width"], h / preset["height"]
    K = [preset["fx"] * sx, 0.0, (w - 1) / 2, 0.0, preset["fy"] * sy, (h - 1) / 2, 0.0, 0.0, 1.0]
    k_parts = int(rng.integers(config.parts[0], config.parts[1] + 1))
    tool_depth, tool_mask, tool_boxes = _scene(rng, w, h, 1)
    parts_depth, parts_mask, part_boxes = _scene(rng, w, h, k_parts)
    parts = [
        PartLabel(
            index=i,
            family=str(rng.choice(FAMILIES)),
            source=str(rng.choice(SOURCES)),
            box=part_boxes[i],
            mask_id=i + 1,
            pose=_pose(rng),
            visible_fraction=float(rng.uniform(0.5, 1.0)),
            symmetry=ROD if i % 2 else ASYMMETRIC,
        )
        for i in range(k_parts)
    ]
    pair_keys = [(i, j) for i in range(k_parts) for j in range(i + 1, k_parts)]
    target = pair_keys[int(rng.integers(len(pair_keys)))]
    pairs = []
    for i, j in pair_keys:
        is_target = (i, j) == target
        fit = (
            float(rng.uniform(0.7, 0.95))
            if is_target
            else float(rng.choice([0.0, rng.uniform(0.1, 0.6)]))
        )
        geo = fit > 0
        pairs.append(
            PairLabel(
                parts=[i, j],
                fitness=fit,
                target=is_target,
                attach_xyz=[[float(v) for v in rng.normal(0, 0.1, 3)] for _ in range(2)]
                if geo
                else None,
                attach_uv=[
                    [float(rng.uniform(0, w - 1)), float(rng.uniform(0, h - 1))] for _ in range(2)
                ]
                if geo
                else None,
                quaternions=[_pose(rng).orientation for _ in range(2)] if geo else None,
            )
        )
    tb = tool_boxes[0]
    tool = ToolLabel(
        family=str(rng.choice(FAMILIES)),
        source="procedural",
        box=tb,
        mask_id=1,
        pose=_pose(rng),
        visible_fraction=1.0,
        attach_xyz=[0.0, 0.0, 0.8],
        attach_uv=[(tb[0] + tb[2]) / 2, (tb[1] + tb[3]) / 2],
        symmetry=ASYMMETRIC,
    )
    return Sample(
        job_seed=job_seed,
        scene_index=scene_index,
        camera=Camera(width=w, height=h, K=K, pose_world=_pose(rng)),
        noise={"model": config.noise, "sigma_mm": 1.5},
        tool=tool,
        parts=parts,
        pairs=pairs,
        tool_depth=tool_depth,
        tool_mask=tool_mask,
        parts_depth=parts_depth,
        parts_mask=parts_mask,
        generator=__version__,
        framing=config.framing(),
    )
