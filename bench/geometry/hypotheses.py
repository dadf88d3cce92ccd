"""Would a second guess build? The target pair on the labels' boxes, planned and executed once
for every combination of the geometry branch's top-k (face, end) classes of its two parts, and
whether a match of the built tool with the reference tool seen in the tool depth picks one
that builds.

    .venv/bin/python bench/geometry/hypotheses.py --ckpt datasets/checkpoints/default/model.pt \
        --shards /work/runs/ref3/data/test --limit 200 --k 3 --out hypotheses.json

Per combination: the class's rotation (the branch's heading and tilt for that face and end),
its attach point in 3D (the close-up's for the top class, the second look's for the others),
the pair's quaternions R_tool R_k^T, then `make_plan` and `execute` as `tcrobot sim` does. The
match: each part's seen surface and its shadow on the table (the planner's estimate of its
volume) turned by the combination's rotations about its attach point, the two joined there,
and their top-down occupancy above four heights (4 mm to 4.5 cm, 4 mm cells) compared with the
reference tool's by the best IoU over translations (`cv2.matchTemplate`).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time

import cv2
import numpy as np
import torch
from scipy.spatial.transform import Rotation
from tcgen.camera import depth_m
from tcgen.shards import ShardReader
from tcmodel.model.poses import ENDS, axis_angle, compose, yaw_of
from tcmodel.predict import labelled_boxes, load
from tcrobot.perception import PerceptionError, perceive
from tcrobot.plan import make_plan, seen_volume
from tcrobot.prediction import Prediction, PredictionError, oracle
from tcrobot.sim import execute
from tcrobot.trials import rebuilt_scene, tasks_of

CELL = 0.004  # m
LEVELS = (0.004, 0.012, 0.025, 0.045)  # m above the table


def branch_outputs(predictor, sample):
    """The model on the labels' boxes: the parts' `Poses` and the tool's rotation (3, 3)."""
    boxes = labelled_boxes(sample)
    out, _ = predictor.outputs(sample.tool_depth, sample.parts_depth, sample.camera, boxes)
    return out.objects.part_poses, out.objects.tool_rotations[0].double().numpy()


def top_classes(poses, n: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Part n's k most likely classes: camera-frame rotations (k, 3, 3), attach points (k, 3)
    and log-probabilities (k,)."""
    logp = torch.log_softmax(poses.logits[n].flatten(), 0)
    top = logp.argsort(descending=True)[:k]
    face, end = top // ENDS, top % ENDS
    each = poses.subset(torch.full((len(top),), n))  # part n once per class
    rows = torch.arange(len(top))
    yaw = yaw_of(axis_angle(each.doubled[rows, face]), end)
    R = each.frames @ compose(face, yaw, each.tilt[rows, face])
    points = each.points(face, end, yaw)
    if poses.refined is not None:
        points[0] = poses.refined[n]
    return R.double().numpy(), points.double().numpy(), logp[top].double().numpy()


def occupancy(points: np.ndarray) -> np.ndarray:
    """(h, w, levels) top-down occupancy above LEVELS of table-frame points (N, 3)."""
    lo = points[:, :2].min(0) - 2 * CELL
    cells = np.floor((points[:, :2] - lo) / CELL).astype(int)
    w, h = cells.max(0) + 3
    height = np.zeros((h, w), np.float32)
    np.maximum.at(height, (cells[:, 1], cells[:, 0]), points[:, 2].astype(np.float32))
    height = cv2.morphologyEx(height, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    return np.stack([(height > level).astype(np.float32) for level in LEVELS], -1)


def match(built: np.ndarray, reference: np.ndarray) -> tuple[float, list[float]]:
    """Best IoU, over translations, of the built tool's occupancy with the reference's: over
    all LEVELS at once, and at each level alone."""
    built = built - [0.0, 0.0, built[:, 2].min()]  # resting on the table
    b = occupancy(built)
    H = 2 * max(b.shape[0], reference.shape[0]) + 4
    W = 2 * max(b.shape[1], reference.shape[1]) + 4
    canvas = np.zeros((H, W, len(LEVELS)), np.float32)
    y0, x0 = (H - reference.shape[0]) // 2, (W - reference.shape[1]) // 2
    canvas[y0 : y0 + reference.shape[0], x0 : x0 + reference.shape[1]] = reference

    def iou(c: np.ndarray, t: np.ndarray) -> float:  # c: the reference on its canvas
        best = float(cv2.matchTemplate(c, t, cv2.TM_CCORR).max())
        return best / max(float(t.sum() + c.sum()) - best, 1e-9)

    levels = [iou(canvas[..., i].copy(), b[..., i].copy()) for i in range(len(LEVELS))]
    return iou(canvas, b), levels


def builds(sample, scene, base: Prediction, rotations: np.ndarray, xyz: np.ndarray) -> bool:
    """Whether the pair of `base` (the oracle's boxes and target pair) builds, its parts given
    the pair's rotations R_tool R_k^T (2, 3, 3) and camera-frame attach points xyz (2, 3)."""
    quaternions = Rotation.from_matrix(rotations).as_quat()
    uv = sample.camera.project(xyz)
    prediction = Prediction(base.boxes, base.pair, 1.0, uv, quaternions, attach_xyz=xyz)
    try:
        plan = make_plan(prediction, sample.parts_depth, sample.camera)
        return bool(execute(scene, plan).success)
    except (PerceptionError, PredictionError):
        return False


def combinations(predictor, sample, scene, k: int) -> list[dict] | None:
    """Every (class of part a, class of part b) of the target: its match, log-probability and
    whether it builds; None when perception finds no part or no tool in its box."""
    poses, R_tool = branch_outputs(predictor, sample)
    position = {p.index: j for j, p in enumerate(sample.parts)}
    classes = [top_classes(poses, position[i], k) for i in sample.target.parts]
    base = oracle(sample)
    try:
        parts_view = perceive(depth_m(sample.parts_depth), sample.camera)
        tool_view = perceive(depth_m(sample.tool_depth), sample.camera)
        tool = tool_view.table_points[tool_view.part_pixels(np.asarray(sample.tool.box, float))]
        masks = [parts_view.part_pixels(base.boxes[base.pair[m]]) for m in (0, 1)]
    except PerceptionError:
        return None
    reference = occupancy(tool.astype(np.float64))
    T = parts_view.table_from_camera.astype(np.float64)
    volumes = [seen_volume(parts_view.table_points[mask].astype(np.float64)) for mask in masks]
    out = []
    for choice in itertools.product(range(k), repeat=2):
        rotations = [R_tool @ classes[m][0][choice[m]].T for m in (0, 1)]
        xyz = np.stack([classes[m][1][choice[m]] for m in (0, 1)])
        built = np.concatenate(
            [
                (volumes[m] - (T[:3, :3] @ xyz[m] + T[:3, 3])) @ (T[:3, :3] @ R @ T[:3, :3].T).T
                for m, R in enumerate(rotations)
            ]
        )
        built_ok = builds(sample, scene, base, np.stack(rotations), xyz)
        logps = [float(classes[m][2][choice[m]]) for m in (0, 1)]
        overall, levels = match(built, reference)
        out.append({"classes": choice, "match": overall, "match_levels": levels,
                    "logp": sum(logps), "logp_parts": logps, "built": built_ok})  # fmt: skip
    return out


def summary(rows: list[dict]) -> dict:
    """Builds of the top classes, of the best combination, of the best match (+ w log p)."""

    def pick(key) -> int:
        return sum(max(r["combinations"], key=key)["built"] for r in rows)

    out = {
        "samples": len(rows),
        "top_classes": sum(r["combinations"][0]["built"] for r in rows),
        "any_combination": sum(any(c["built"] for c in r["combinations"]) for r in rows),
        "best_match": pick(lambda c: c["match"]),
    }
    for w in (0.02, 0.05):
        out[f"best_match_plus_{w}_logp"] = pick(lambda c, w=w: c["match"] + w * c["logp"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--shards", required=True)
    ap.add_argument("--limit", type=int, default=200)
    ap.add_argument("--k", type=int, default=3, help="classes per part")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(1)
    predictor = load(a.ckpt)
    readers: dict[str, ShardReader] = {}
    rows, start = [], time.perf_counter()
    for n, (shard, k) in enumerate(tasks_of(a.shards, a.limit), 1):
        reader = readers.setdefault(shard, ShardReader(shard))
        sample = reader[k]
        scene = rebuilt_scene(reader, sample)
        found = combinations(predictor, sample, scene, a.k)
        if found is not None:
            rows.append({"shard": shard, "scene_index": k, "combinations": found})
        if n % 20 == 0:
            took = time.perf_counter() - start
            print(f"{n} samples ({took:.0f} s): {json.dumps(summary(rows))}", file=sys.stderr)
    with open(a.out, "w") as f:
        json.dump({"ckpt": a.ckpt, "k": a.k, "summary": summary(rows), "rows": rows}, f)
    print(json.dumps(summary(rows)))


if __name__ == "__main__":
    main()
