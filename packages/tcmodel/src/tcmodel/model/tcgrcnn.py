"""TC-GRCNN (the paper's Fig. 3) and its ablations, composed of named, swappable stages."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn
from torchvision.ops import box_iou, nms

from ..config import ModelConfig
from .boxes import build_box_head
from .ggnn import build_relation
from .heads import Heads
from .pairs import PairFeatures, enumerate_pairs
from .rois import RoIs
from .rpn import build_rpn, image_list
from .trunk import Trunk


@dataclass
class TCOutput:
    """Everything one forward produces, in input pixels; pairs are listed sample after sample."""

    tool_boxes: list[Tensor]  # per sample (1, 4)
    part_boxes: list[Tensor]  # per sample (n, 4): the candidate parts the pairs index
    tool_scores: list[Tensor] | None  # objectness, None when ground-truth boxes were used
    part_scores: list[Tensor] | None
    pairs: Tensor  # (P, 2) part indices within the sample, i < j
    owner: Tensor  # (P,) sample of each pair
    logits: Tensor  # (P,)
    scores: Tensor  # (P,) softmax of the logits over the pairs of one sample
    attach_uv: Tensor  # (P, 2, 2) pixels (u, v) of the attach point of part i and part j
    attach_scale: Tensor  # (P, 2, 2) RoI width, height of each part: the unit of the regression
    quaternions: Tensor  # (P, 2, 4) unit (x, y, z, w), camera frame
    losses: dict[str, Tensor] = field(default_factory=dict)

    def sample(self, s: int) -> dict[str, Any]:
        """The outputs of sample s, detached, on the CPU."""
        m = self.owner == s
        out = {
            "tool_box": self.tool_boxes[s].detach().cpu(),
            "part_boxes": self.part_boxes[s].detach().cpu(),
            "pairs": self.pairs[m].cpu(),
            "scores": self.scores[m].detach().cpu(),
            "attach_uv": self.attach_uv[m].detach().cpu(),
            "quaternions": self.quaternions[m].detach().cpu(),
        }
        if self.part_scores is not None and self.tool_scores is not None:
            out["part_scores"] = self.part_scores[s].detach().cpu()
            out["tool_score"] = self.tool_scores[s].detach().cpu()
        return out


def segment_log_softmax(x: Tensor, owner: Tensor) -> Tensor:
    """log_softmax of x over the entries that share an owner (the pairs of one sample)."""
    n = int(owner.max()) + 1 if owner.numel() else 0
    top = torch.full((n,), -torch.inf, dtype=x.dtype, device=x.device)
    top = top.scatter_reduce(0, owner, x.detach(), reduce="amax")
    z = x - top[owner]
    total = torch.zeros((n,), dtype=x.dtype, device=x.device).index_add(0, owner, z.exp())
    return z - total.log()[owner]


def jitter_boxes(boxes: Tensor, sigma: float, size: tuple[int, int]) -> Tensor:
    """Ground-truth boxes moved and resized by a few percent, so training sees RPN-like boxes."""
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


def with_false_parts(target: dict[str, Tensor], extra: Tensor) -> dict[str, Tensor]:
    """`target` with `extra` boxes appended as parts that are not parts (pairs of fitness 0).

    The RPN's false detections are candidates at evaluation; training the pair branch on them
    too teaches it that a pair with a non-part in it is not the answer.
    """
    n, f = len(target["part_boxes"]), len(extra)
    if f == 0:
        return target
    old = [(i, j) for i in range(n) for j in range(i + 1, n)]
    new = [(i, j) for i in range(n + f) for j in range(i + 1, n + f)]
    rows = torch.tensor([new.index(ij) for ij in old], device=extra.device)
    out = dict(target)
    out["part_boxes"] = torch.cat([target["part_boxes"], extra])
    for key in ("fitness", "attach_uv", "quaternions", "geometry"):
        v = target[key]
        grown = v.new_zeros((len(new), *v.shape[1:]))
        grown[rows] = v
        out[key] = grown
    out["target"] = rows[target["target"]]
    return out


class Detector(nn.Module):
    """RPN proposals -> the tool's box and the candidate parts' boxes used at evaluation."""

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


class TCGRCNN(nn.Module):
    """Tool depth + parts depth -> boxes, ranked pairs, attach points and rotations.

    The stages are the paper's Fig. 3, each a module: `trunk`, `rpn`, `detector`, `rois`,
    `pair_features`, `relation` (GGNN, or none for TC-RCNN) and `heads`; the four variants
    differ only in `rois` (square or original) and `relation`.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        from ..losses import Criterion  # losses import the model's output type

        self.cfg = cfg
        self.trunk = Trunk(cfg)
        self.rpn = build_rpn(cfg, self.trunk.out_channels)
        self.box_head = build_box_head(cfg, self.trunk.out_channels)
        self.detector = Detector(cfg)
        self.rois = RoIs(cfg, self.trunk.stride)
        self.pair_features = PairFeatures(cfg, self.trunk.out_channels)
        self.relation = build_relation(cfg, self.pair_features.out_features)
        self.heads = Heads(self.relation.out_features)
        self.criterion = Criterion()

    @torch.no_grad()
    def add_false_detections(
        self,
        proposals: list[Tensor],
        objectness: list[Tensor],
        targets: list[dict[str, Tensor]],
        size: tuple[int, int],
    ) -> list[dict[str, Tensor]]:
        """Targets with up to `hard_negatives` of the detector's false positives as parts."""
        _, _, part_boxes, part_scores = self.detector(proposals, objectness, size)
        out = []
        for t, boxes, scores in zip(targets, part_boxes, part_scores, strict=True):
            room = self.cfg.max_parts - len(t["part_boxes"])
            keep = scores >= self.cfg.det_score
            if room > 0 and bool(keep.any()):
                boxes = boxes[keep]
                # a box about a true part (same centre, other size) is the detector's to drop:
                # under SR it reads the same features as the part, so only boxes away from
                # every part are taught as non-parts
                gt = t["part_boxes"]
                c = (boxes[:, None, :2] + boxes[:, None, 2:]) / 2
                inside = ((c >= gt[None, :, :2]) & (c <= gt[None, :, 2:])).all(-1).any(1)
                iou = box_iou(boxes, gt).max(dim=1).values
                false = boxes[(iou < 0.3) & ~inside][: min(room, self.cfg.hard_negatives)]
                t = with_false_parts(t, false)
            out.append(t)
        return out

    def forward(
        self, tool: Tensor, parts: Tensor, targets: list[dict[str, Tensor]] | None = None
    ) -> TCOutput:
        """tool, parts: (B, 1, h, w) prepared depth. With targets, the pair branch reads the
        ground-truth boxes (jittered while training) and the losses are filled in."""
        b = tool.shape[0]
        size = (int(tool.shape[-1]), int(tool.shape[-2]))
        features = self.trunk(torch.cat([tool, parts]))

        box_targets = None
        if targets is not None:
            box_targets = [t["tool_box"] for t in targets] + [t["part_boxes"] for t in targets]
            box_targets = [
                {"boxes": b, "labels": b.new_ones(len(b), dtype=torch.int64)} for b in box_targets
            ]
        images = image_list(torch.cat([tool, parts]))
        proposals, objectness, rpn_losses = self.rpn(images, {"0": features}, box_targets)
        detections, box_losses = self.box_head(
            {"0": features},
            proposals,
            images.image_sizes,
            box_targets if self.training else None,
        )
        if box_losses:
            rpn_losses["box_class"] = box_losses["loss_classifier"]
            rpn_losses["box_reg"] = box_losses["loss_box_reg"]

        if targets is None:
            tool_boxes, tool_scores, part_boxes, part_scores = self.detector(
                [d["boxes"] for d in detections], [d["scores"] for d in detections], size
            )
        else:
            sigma = self.cfg.box_jitter if self.training else 0.0
            if self.training and self.cfg.hard_negatives > 0:
                targets = self.add_false_detections(proposals, objectness, targets, size)
            tool_boxes = [jitter_boxes(t["tool_box"], sigma, size) for t in targets]
            part_boxes = [jitter_boxes(t["part_boxes"], sigma, size) for t in targets]
            tool_scores = part_scores = None

        tool_pooled, _ = self.rois(features[:b], tool_boxes, "tool")
        part_pooled, part_rois = self.rois(features[b:], part_boxes, "part")
        counts = [len(p) for p in part_boxes]
        pairs, owner = enumerate_pairs(counts, device=tool.device)
        phi = self.pair_features(part_pooled, tool_pooled, counts, pairs, owner)
        out = self.heads(self.relation(phi, owner))

        # attach points are regressed in units of each part's RoI, about its box centre
        first = torch.tensor([0, *counts], device=tool.device).cumsum(0)[:-1]
        index = first[owner][:, None] + pairs  # (P, 2) rows of the concatenated part boxes
        boxes = torch.cat(part_boxes)[index]
        centre = (boxes[..., :2] + boxes[..., 2:]) / 2
        scale = (part_rois[index][..., 2:] - part_rois[index][..., :2]).clamp(min=1.0)
        result = TCOutput(
            tool_boxes=tool_boxes,
            part_boxes=part_boxes,
            tool_scores=tool_scores,
            part_scores=part_scores,
            pairs=pairs,
            owner=owner,
            logits=out.logits,
            scores=segment_log_softmax(out.logits, owner).exp(),
            attach_uv=centre + out.attach * scale,
            attach_scale=scale,
            quaternions=out.quaternions,
        )
        if targets is not None:
            result.losses = {**rpn_losses, **self.criterion(result, targets)}
        return result
