"""The paper's metrics (ATS, ATS-T, APE, RQE) and fairer ones (Euclidean APE, symmetry-aware
geodesic rotation error, box AP50), on predicted boxes, as DESIGN.md defines them.

Everything here is numpy on one prediction at a time, in the sample's own pixels, so a metric can
be checked on a hand-made prediction without a model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tcgen import Sample

from .symmetry import PairMatch, PartLabel, Symmetry, match_pair, match_part

THRESHOLDS = (0.5, 0.7, 0.9)
IOU_MATCH = 0.5
ROT_ACCURATE_DEG = 30.0  # rot_acc_30: a target part's rotation within this, symmetry-aware


# ------------------------------------------------------------------------------ quaternions


def _unit(q: Sequence[float]) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q / max(np.linalg.norm(q), 1e-12)


def sign_aligned_abs_error(pred: Sequence[float], gt: Sequence[float]) -> float:
    """Mean absolute component error after flipping pred to the sign of gt (q and -q agree)."""
    p, g = _unit(pred), _unit(gt)
    if np.dot(p, g) < 0:
        p = -p
    return float(np.abs(p - g).mean())


def rotation_error_deg(
    pred: Sequence[float],
    gt: Sequence[float],
    part_orientation: Sequence[float] | None = None,
    symmetry: dict[str, Any] | None = None,
) -> float:
    """Geodesic angle between two rotations of a part, in degrees; for a symmetric part (its
    label's schema 2 `symmetry` and its orientation on the table), the least angle over the
    rotations that build the same tool (`tcmodel.symmetry`)."""
    sym = Symmetry.parse(symmetry)
    if sym is None or part_orientation is None:
        p, g = _unit(pred), _unit(gt)
        return math.degrees(2.0 * math.acos(float(np.clip(abs(np.dot(p, g)), 0.0, 1.0))))
    label = PartLabel(_unit(gt), np.zeros(3), np.zeros(3), _unit(part_orientation), sym)
    return math.degrees(match_part(_unit(pred), label)[0])


# ------------------------------------------------------------------------------ boxes


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, 4) x (k, 4) -> (n, k) IoU of x1 y1 x2 y2 boxes."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_a = np.clip(a[:, 2:] - a[:, :2], 0, None).prod(-1)
    area_b = np.clip(b[:, 2:] - b[:, :2], 0, None).prod(-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def match_boxes(pred: np.ndarray, gt: np.ndarray, threshold: float = IOU_MATCH) -> np.ndarray:
    """For each predicted box, the ground-truth box it stands for (or -1): one-to-one, greedy by
    IoU, at IoU >= threshold."""
    iou = box_iou(pred, gt)
    match = np.full(iou.shape[0], -1, dtype=np.int64)
    if iou.size == 0:
        return match
    iou = iou.copy()
    while True:
        i, j = np.unravel_index(np.argmax(iou), iou.shape)
        if iou[i, j] < threshold:
            return match
        match[i] = j
        iou[i, :] = -1.0
        iou[:, j] = -1.0


def detections_tp(
    boxes: np.ndarray, scores: np.ndarray, gt: np.ndarray, threshold: float = IOU_MATCH
) -> list[tuple[float, bool]]:
    """(score, true positive) of each detection, matched in score order (the VOC protocol)."""
    iou = box_iou(boxes, gt)
    taken = np.zeros(len(gt), dtype=bool)
    out = []
    for i in np.argsort(-np.asarray(scores), kind="stable"):
        tp = False
        if iou.shape[1]:
            cand = np.where(~taken, iou[i], -1.0)
            j = int(np.argmax(cand))
            if cand[j] >= threshold:
                taken[j] = tp = True
        out.append((float(scores[i]), tp))
    return out


def average_precision(detections: list[tuple[float, bool]], n_gt: int) -> float:
    """Area under the interpolated precision-recall curve (all points, VOC 2010+)."""
    if n_gt == 0:
        return float("nan")
    if not detections:
        return 0.0
    d = sorted(detections, key=lambda x: -x[0])
    tp = np.cumsum([t for _, t in d])
    fp = np.cumsum([not t for _, t in d])
    recall = np.concatenate([[0.0], tp / n_gt, [1.0]])
    precision = np.concatenate([[1.0], tp / np.maximum(tp + fp, 1), [0.0]])
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.where(recall[1:] != recall[:-1])[0]
    return float(np.sum((recall[steps + 1] - recall[steps]) * precision[steps + 1]))


# ------------------------------------------------------------------------------ per sample


@dataclass
class Prediction:
    """One prediction in the sample's own pixels; `pairs` index `part_boxes`, i < j."""

    tool_box: np.ndarray  # (4,)
    tool_score: float
    part_boxes: np.ndarray  # (n, 4)
    part_scores: np.ndarray  # (n,)
    pairs: np.ndarray  # (P, 2)
    scores: np.ndarray  # (P,) fitness scores
    attach_uv: np.ndarray  # (P, 2, 2)
    quaternions: np.ndarray  # (P, 2, 4)
    # (P, 2, 3) camera-frame attach points in metres, from a model that knows them in 3D
    attach_xyz: np.ndarray | None = None
    # from a model with the pairs' family term: the family each object is most likely of, and
    # that probability (the tool's first, then each part's)
    families: list[tuple[str, float]] | None = None


@dataclass
class SampleScore:
    correct: bool  # the top-scored pair is the target pair
    top_score: float
    ape_abs: float | None = None  # None where the target parts were not both detected
    ape_euclid: float | None = None
    rqe: float | None = None
    rot_deg: float | None = None
    rot_parts: list[float] = field(default_factory=list)  # each target part's rotation error
    detections: list[tuple[float, bool]] = field(default_factory=list)
    n_gt: int = 0
    target_found: bool = False  # both target parts have a detection at IoU >= 0.5
    tool_found: bool = False  # the tool's box is at IoU >= 0.5


def score_sample(pred: Prediction, sample: Sample) -> SampleScore:
    """How one prediction fares on one sample, every metric's share of it."""
    gt_boxes = np.array([p.box for p in sample.parts], dtype=np.float64)
    position = {p.index: k for k, p in enumerate(sample.parts)}
    target = sample.target
    t0, t1 = position[target.parts[0]], position[target.parts[1]]
    match = match_boxes(pred.part_boxes, gt_boxes)

    top = int(np.argmax(pred.scores)) if len(pred.scores) else -1
    correct = False
    top_score = float(pred.scores[top]) if top >= 0 else 0.0
    if top >= 0:
        a, b = pred.pairs[top]
        correct = {int(match[a]), int(match[b])} == {t0, t1}

    out = SampleScore(correct=correct, top_score=top_score)
    # box AP over both images' objects: the parts, and the tool
    out.detections = detections_tp(pred.part_boxes, pred.part_scores, gt_boxes)
    out.detections += detections_tp(
        pred.tool_box[None], np.array([pred.tool_score]), np.array([sample.tool.box])
    )
    out.n_gt = len(gt_boxes) + 1
    out.target_found = {t0, t1} <= set(match.tolist())
    out.tool_found = out.detections[-1][1]

    # geometry: the predicted pair standing for the target pair, wherever it ranks
    for k, (a, b) in enumerate(pred.pairs):
        ma, mb = int(match[a]), int(match[b])
        if {ma, mb} != {t0, t1} or target.attach_uv is None or target.quaternions is None:
            continue
        order = [0, 1] if ma == t0 else [1, 0]  # which label entry each predicted part is
        q = np.asarray(pred.quaternions[k], dtype=np.float64)
        q_gt = np.asarray(target.quaternions, dtype=np.float64)[order]
        out.rqe = float(np.mean([sign_aligned_abs_error(q[m], q_gt[m]) for m in range(2)]))
        # APE and rotation error against the equivalent label nearest the predicted rotations
        match, uv_gt = nearest_label(sample, [sample.parts[ma], sample.parts[mb]], order, q)
        out.rot_parts = [float(r) for r in match.rot_deg]
        uv = np.asarray(pred.attach_uv[k], dtype=np.float64)
        out.ape_abs = float(np.abs(uv - uv_gt).mean())
        out.ape_euclid = float(np.linalg.norm(uv - uv_gt, axis=1).mean())
        out.rot_deg = float(np.mean(out.rot_parts))
        break
    return out


def nearest_label(
    sample: Sample, parts: Sequence[Any], order: Sequence[int], q: np.ndarray
) -> tuple[PairMatch, np.ndarray]:
    """The target's label equivalent under the parts' and the tool's symmetries that is nearest
    the predicted quaternions `q` (2, 4) (each part's rotation error, its attach point and
    quaternion), and its attach points (2, 2) in pixels; `parts` are the predicted pair's
    labelled parts, `order` the target label's entry for each."""
    target = sample.target
    labels = [
        PartLabel(
            np.asarray(target.quaternions[order[m]], dtype=np.float64),
            np.asarray(target.attach_xyz[order[m]], dtype=np.float64),
            np.asarray(part.pose.position, dtype=np.float64),
            np.asarray(part.pose.orientation, dtype=np.float64),
            Symmetry.parse(part.symmetry),
        )
        for m, part in enumerate(parts)
    ]
    match = match_pair(
        q, labels, sample.tool.pose.orientation, Symmetry.parse(sample.tool.symmetry)
    )
    uv = np.asarray(target.attach_uv, dtype=np.float64)[list(order)]
    moved = sample.camera.project(match.points) - sample.camera.project(
        np.stack([lab.point for lab in labels])
    )
    return match, uv + moved


def summarise(scores: Sequence[SampleScore]) -> dict[str, Any]:
    """The metric part of `tcmodel eval`'s report; ATS values are fractions."""
    n = len(scores)

    def mean(values: list[float | None]) -> float | None:
        v = [x for x in values if x is not None]
        return float(np.mean(v)) if v else None

    detections = [d for s in scores for d in s.detections]
    rot = [r for s in scores for r in s.rot_parts]
    ap = average_precision(detections, sum(s.n_gt for s in scores)) if n else None
    return {
        "samples": n,
        "ats": float(np.mean([s.correct for s in scores])) if n else None,
        "ats_t": {
            str(t): float(np.mean([s.correct and s.top_score > t for s in scores])) if n else None
            for t in THRESHOLDS
        },
        "ape_px": mean([s.ape_abs for s in scores]),
        "ape_euclid_px": mean([s.ape_euclid for s in scores]),
        "rqe": mean([s.rqe for s in scores]),
        "rot_deg": mean([s.rot_deg for s in scores]),
        "rot_deg_median": float(np.median(rot)) if rot else None,
        "rot_acc_30": float(np.mean([r <= ROT_ACCURATE_DEG for r in rot])) if rot else None,
        "box_ap50": ap,
        "geometry_samples": sum(s.ape_abs is not None for s in scores),
    }


def breakdown(scores: Sequence[SampleScore], keys: Sequence[str]) -> dict[str, dict[str, Any]]:
    """ATS, APE and rotation error per group (keys[k] is sample k's group: its part count, its
    tool family), so a report says where the model fails, not only how often."""
    groups: dict[str, list[SampleScore]] = {}
    for key, score in zip(keys, scores, strict=True):
        groups.setdefault(key, []).append(score)
    out = {}
    for key in sorted(groups, key=lambda k: (len(k), k)):
        full = summarise(groups[key])
        out[key] = {k: full[k] for k in ("samples", "ats", "ape_px", "rot_deg")}
    return out
