"""Training-time changes to a sample's targets before the pair branch reads them: jittered
ground-truth boxes, and false detections added as candidates that belong to no construction."""

from __future__ import annotations

import torch
from torch import Tensor
from torchvision.ops import box_iou

from .families import UNKNOWN

# per-pair target entries, rows in the model's pair order (0,1), (0,2), ..., (1,2), ...
PAIR_KEYS = (
    "fitness",
    "attach_uv",
    "quaternions",
    "geometry",
    "equiv_uv",
    "equiv_q",
    "equiv_valid",
)

# per-part target entries, rows in the order of part_boxes
PART_KEYS = ("obj_uv", "obj_q", "obj_xyz", "obj_valid", "part_families")


def jitter_boxes(boxes: Tensor, sigma: float, size: tuple[int, int]) -> Tensor:
    """Ground-truth boxes moved and resized by a few percent, so training sees detector-like
    boxes."""
    if sigma <= 0 or boxes.numel() == 0:
        return boxes
    wh = (boxes[:, 2:] - boxes[:, :2]).clamp(min=1.0)
    c = (boxes[:, :2] + boxes[:, 2:]) / 2 + torch.randn_like(wh) * sigma * wh
    wh = wh * torch.exp(torch.randn_like(wh) * sigma)
    out = torch.cat([c - wh / 2, c + wh / 2], dim=1)
    w, h = size
    return torch.stack(
        [
            out[:, 0].clamp(0, w),
            out[:, 1].clamp(0, h),
            out[:, 2].clamp(0, w),
            out[:, 3].clamp(0, h),
        ],
        dim=1,
    )


def with_false_parts(target: dict[str, Tensor], extra: Tensor) -> dict[str, Tensor]:
    """`target` with `extra` boxes appended as parts that are not parts (pairs of fitness 0).

    The detector's false detections are candidates at evaluation; training the pair branch on
    them too teaches it that a pair with a non-part in it is not the answer.
    """
    n, f = len(target["part_boxes"]), len(extra)
    if f == 0:
        return target
    old = [(i, j) for i in range(n) for j in range(i + 1, n)]
    new = [(i, j) for i in range(n + f) for j in range(i + 1, n + f)]
    rows = torch.tensor([new.index(ij) for ij in old], device=extra.device)
    out = dict(target)
    out["part_boxes"] = torch.cat([target["part_boxes"], extra])
    for key in PAIR_KEYS:
        v = target[key]
        grown = v.new_zeros((len(new), *v.shape[1:]))
        grown[rows] = v
        out[key] = grown
    for key in PART_KEYS:
        if key in target:
            v = target[key]
            pad = UNKNOWN if key == "part_families" else 0  # a false box is of no family
            out[key] = torch.cat([v, v.new_full((f, *v.shape[1:]), pad)])
    out["target"] = rows[target["target"]]
    return out


def false_parts(
    target: dict[str, Tensor], boxes: Tensor, scores: Tensor, score: float, room: int
) -> Tensor:
    """Up to `room` of one sample's detections (scored >= `score`) that are false: away from
    every labelled part. A box about a true part (same centre, other size) is the detector's to
    drop: under SR it reads the same features as the part, so it is not taught as a non-part."""
    keep = scores >= score
    if room <= 0 or not bool(keep.any()):
        return boxes[:0]
    boxes = boxes[keep]
    gt = target["part_boxes"]
    c = (boxes[:, None, :2] + boxes[:, None, 2:]) / 2
    inside = ((c >= gt[None, :, :2]) & (c <= gt[None, :, 2:])).all(-1).any(1)
    iou = box_iou(boxes, gt).max(dim=1).values
    return boxes[(iou < 0.3) & ~inside][:room]
