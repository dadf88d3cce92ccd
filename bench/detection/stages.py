"""Where a checkpoint loses the parts: the share of labelled parts (and tools) that each
detection stage still finds at IoU >= 0.5 (the RPN's proposals, the box stage's detections
scored >= det_score, the detector's candidates), the box stage's best score on the target
pair's parts against the other parts, and the samples whose target pair was lost.

    .venv/bin/python bench/detection/stages.py --ckpt RUN/last.pt --shards SHARDS [--limit N]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from tcmodel.data import collate, encode
from tcmodel.evaluate import iter_samples
from tcmodel.model.detection import propose_and_detect
from tcmodel.predict import load
from torchvision.ops import box_iou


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
    for name, v in stages.items():
        print(f"{name}: {np.mean(v):.1%} of {len(v)} found at IoU >= 0.5")
    for kind, v in scores.items():
        share = np.mean(np.array(v) >= cfg.det_score)
        print(f"{kind} parts: best box score mean {np.mean(v):.2f}, {share:.0%} >= {cfg.det_score}")
    print(f"target pair lost by the detector: {len(lost)} samples {lost[:20]}")


if __name__ == "__main__":
    main()
