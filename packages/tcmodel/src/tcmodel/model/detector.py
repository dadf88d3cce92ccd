"""The box stage's detections -> the tool's box and the candidate parts the pair branch reads at
evaluation (and, while training, the false detections it is taught to reject)."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torchvision.ops import nms

from ..config import ModelConfig


def suppress_contained(boxes: Tensor, threshold: float) -> Tensor:
    """Indices of boxes (sorted by score) kept when, of two boxes one of which lies mostly inside
    the other, the lower-scored is dropped: the RPN scores a part's halves and a box around it
    high too, plain NMS keeps them (their IoU is low), and parts on a table rarely nest."""
    if len(boxes) == 0 or threshold >= 1.0:
        return torch.arange(len(boxes), device=boxes.device)
    lt = torch.maximum(boxes[:, None, :2], boxes[None, :, :2])
    rb = torch.minimum(boxes[:, None, 2:], boxes[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area = (boxes[:, 2:] - boxes[:, :2]).clamp(min=1e-6).prod(-1)
    inside = (inter / torch.minimum(area[:, None], area[None, :])).cpu().numpy() >= threshold
    keep: list[int] = []
    for i in range(len(boxes)):  # the smaller share inside the other, greedy in score order
        if not inside[i, keep].any():
            keep.append(i)
    return torch.tensor(keep, dtype=torch.long, device=boxes.device)


class Detector(nn.Module):
    """Scored boxes of the tool images then the parts images (2B lists) -> per sample the tool's
    box and score and the candidate parts' boxes and scores, best first."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.score, self.nms, self.max_parts = cfg.det_score, cfg.det_nms, cfg.max_parts
        self.contained = cfg.det_contained

    def forward(
        self, boxes: list[Tensor], scores: list[Tensor], size: tuple[int, int]
    ) -> tuple[list[Tensor], list[Tensor], list[Tensor], list[Tensor]]:
        b = len(boxes) // 2
        w, h = size
        whole = boxes[0].new_tensor([[0.0, 0.0, w, h]])
        tool_boxes, tool_scores, part_boxes, part_scores = [], [], [], []
        for tb, ts in zip(boxes[:b], scores[:b], strict=True):
            tool_boxes.append(tb[:1] if len(tb) else whole)
            tool_scores.append(ts[:1] if len(ts) else whole.new_zeros(1))
        for pb, ps in zip(boxes[b:], scores[b:], strict=True):
            keep = nms(pb, ps, self.nms)
            pb, ps = pb[keep], ps[keep]
            keep = suppress_contained(pb, self.contained)[: self.max_parts]
            pb, ps = pb[keep], ps[keep]
            n = max(2, int((ps >= self.score).sum()))  # a pair needs two parts, however unsure
            pb, ps = pb[:n], ps[:n]
            if len(pb) < 2:
                pb = torch.cat([pb, whole.expand(2 - len(pb), 4)])
                ps = torch.cat([ps, ps.new_zeros(2 - len(ps))])
            part_boxes.append(pb)
            part_scores.append(ps)
        return tool_boxes, tool_scores, part_boxes, part_scores
