"""Where a checkpoint loses the parts: the share of labelled parts (and tools) that each
detection stage still finds at IoU >= 0.5 (the RPN's proposals, the box stage's detections
scored >= det_score, the detector's candidates), the box stage's best score on the target
pair's parts against the other parts, the samples whose target pair was lost, and how often the
detector finds a target part by how much of it the depth map shows: the share of its pixels
that read at least `CLEAR_MM` nearer than the table's fitted plane (a blade a few millimetres
thick lying flat is within the Kinect's depth step at 320 px and can read as the table).

    .venv/bin/python bench/detection/stages.py --ckpt RUN/last.pt --shards SHARDS [--limit N]
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import torch
from tcgen import Sample
from tcmodel.data import collate, encode
from tcmodel.evaluate import iter_samples
from tcmodel.model.detection import propose_and_detect
from tcmodel.model.transform import inverse_depth_plane
from tcmodel.predict import load
from torchvision.ops import box_iou

CLEAR_MM = 5.0
SHOWN = (0.02, 0.1, 0.25, 0.5)  # the bins of the share shown


def found(gt: torch.Tensor, boxes: torch.Tensor) -> list[bool]:
    if len(boxes) == 0:
        return [False] * len(gt)
    return (box_iou(gt, boxes).max(1).values >= 0.5).tolist()


def best_score(gt: torch.Tensor, boxes: torch.Tensor, scores: torch.Tensor) -> list[float]:
    """Per labelled box, the best score of a detection at IoU >= 0.5 with it (0 if none)."""
    if len(boxes) == 0:
        return [0.0] * len(gt)
    hit = box_iou(gt, boxes) >= 0.5
    return [float(scores[h].max()) if h.any() else 0.0 for h in hit]


def shown(sample: Sample) -> list[float]:
    """Per part, the share of its visible pixels whose depth reads `CLEAR_MM` or more nearer
    than the table plane fitted to the parts image (0 where none reads)."""
    depth = torch.as_tensor(sample.parts_depth.astype(np.float64)) / 1000.0
    valid = depth > 0
    coef = inverse_depth_plane(depth, valid)
    if coef is None:
        return [0.0] * len(sample.parts)
    h, w = depth.shape
    v, u = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    table = 1.0 / (coef[0] * u + coef[1] * v + coef[2]).clamp(min=1e-6)
    clear = (table - depth) * 1000.0 >= CLEAR_MM
    mask = torch.as_tensor(sample.parts_mask)
    out = []
    for part in sample.parts:
        pixels = (mask == part.mask_id) & valid
        out.append(float(clear[pixels].double().mean()) if pixels.any() else 0.0)
    return out


@torch.no_grad()
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ckpt", required=True)
    p.add_argument("--shards", required=True)
    p.add_argument("--limit", type=int, default=None)
    a = p.parse_args()
    predictor = load(a.ckpt)
    model, cfg = predictor.model, predictor.cfg
    for _, box_head in model.detection_heads:
        box_head.score_thresh = 0.0  # every scored box, to see the target parts' scores
    stages: dict[str, list[bool]] = {}
    scores: dict[str, list[float]] = {"target": [], "other": []}
    lost = []
    by_shown: list[tuple[float, bool]] = []  # each target part's share shown, and found
    for s in iter_samples(a.shards, a.limit):
        batch = collate(
            [encode(s, cfg.input_size, cfg.depth_scale, holes_on_table=cfg.holes_on_table)]
        )
        t = batch.targets[0]
        tool, parts = batch.tool, batch.parts
        levels, _ = model.levels(tool, parts, batch.views)
        images = torch.cat([tool, parts])
        proposals, _, detections, _ = propose_and_detect(
            model.detection_heads, images, levels, None, False
        )
        size = (int(tool.shape[-1]), int(tool.shape[-2]))
        boxes = [d["boxes"] for d in detections]
        kept = [d["scores"] >= cfg.det_score for d in detections]
        tool_box, _, part_boxes, _ = model.detector(boxes, [d["scores"] for d in detections], size)
        for kind, gt, k in (("tool", t["tool_box"], 0), ("parts", t["part_boxes"], 1)):
            stages.setdefault(f"{kind} proposals", []).extend(found(gt, proposals[k]))
            stages.setdefault(f"{kind} box stage", []).extend(found(gt, boxes[k][kept[k]]))
        stages.setdefault("tool detector", []).extend(found(t["tool_box"], tool_box[0]))
        hits = found(t["part_boxes"], part_boxes[0])
        stages.setdefault("parts detector", []).extend(hits)
        target = {k for k, q in enumerate(s.parts) if q.index in s.target.parts}
        for k, v in enumerate(best_score(t["part_boxes"], boxes[1], detections[1]["scores"])):
            scores["target" if k in target else "other"].append(v)
        if not all(hits[k] for k in target):
            lost.append(s.scene_index)
        share = shown(s)
        by_shown += [(share[k], hits[k]) for k in sorted(target)]
    for name, v in stages.items():
        print(f"{name}: {np.mean(v):.1%} of {len(v)} found at IoU >= 0.5")
    for kind, v in scores.items():
        share = np.mean(np.array(v) >= cfg.det_score)
        print(f"{kind} parts: best box score mean {np.mean(v):.2f}, {share:.0%} >= {cfg.det_score}")
    print(f"target pair lost by the detector: {len(lost)} samples {lost[:20]}")
    share, hit = np.array(by_shown).T
    edges = [0.0, *SHOWN, 1.01]
    for lo, hi in itertools.pairwise(edges):
        sel = (share >= lo) & (share < hi)
        rate = f"{hit[sel].mean():.1%} found" if sel.any() else "none"
        print(
            f"target parts with {lo:.0%}-{min(hi, 1):.0%} of their pixels {CLEAR_MM:g} mm clear "
            f"of the table: {int(sel.sum())}, {rate}"
        )


if __name__ == "__main__":
    main()
