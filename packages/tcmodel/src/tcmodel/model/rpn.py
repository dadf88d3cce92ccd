"""Region proposals for the tool and the candidate parts: torchvision's RPN, keeping the scores.

The proposals go on to the box stage (`boxes.py`), whose rescored boxes are the detections; the
objectness scores are kept for the training-time false detections (`TCGRCNN.add_false_detections`).
"""

from __future__ import annotations

from torch import Tensor
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.image_list import ImageList
from torchvision.models.detection.rpn import (
    RegionProposalNetwork,
    RPNHead,
    concat_box_prediction_layers,
)

from ..config import ModelConfig


class ScoredRPN(RegionProposalNetwork):
    """`RegionProposalNetwork` whose forward returns (boxes, scores, losses)."""

    def forward(  # type: ignore[override]
        self,
        images: ImageList,
        features: dict[str, Tensor],
        targets: list[dict[str, Tensor]] | None = None,
    ) -> tuple[list[Tensor], list[Tensor], dict[str, Tensor]]:
        feats = list(features.values())
        objectness, deltas = self.head(feats)
        anchors = self.anchor_generator(images, feats)
        num_anchors_per_level = [o[0].numel() for o in objectness]
        objectness, deltas = concat_box_prediction_layers(objectness, deltas)
        proposals = self.box_coder.decode(deltas.detach(), anchors).view(len(anchors), -1, 4)
        boxes, scores = self.filter_proposals(
            proposals, objectness, images.image_sizes, num_anchors_per_level
        )
        losses: dict[str, Tensor] = {}
        if targets is not None:
            labels, matched = self.assign_targets_to_anchors(anchors, targets)
            regression_targets = self.box_coder.encode(matched, anchors)
            loss_obj, loss_box = self.compute_loss(objectness, deltas, labels, regression_targets)
            losses = {"rpn_objectness": loss_obj, "rpn_box": loss_box}
        return boxes, scores, losses


def build_rpn(cfg: ModelConfig, in_channels: int) -> ScoredRPN:
    """Anchors at the config's scale, one size per FPN level (as torchvision's Faster R-CNN) or
    all sizes on the single level; ratios 1:4 to 4:1 because handles and blades are long."""
    sizes = tuple(max(2.0, s * cfg.scale) for s in cfg.anchor_sizes)
    per_level = tuple((s,) for s in sizes) if cfg.features == "fpn" else (sizes,)
    ratios = (tuple(cfg.aspect_ratios),) * len(per_level)
    anchors = AnchorGenerator(sizes=per_level, aspect_ratios=ratios)
    head = RPNHead(in_channels, anchors.num_anchors_per_location()[0])
    return ScoredRPN(
        anchors,
        head,
        fg_iou_thresh=cfg.rpn_fg_iou,
        bg_iou_thresh=cfg.rpn_bg_iou,
        batch_size_per_image=cfg.rpn_batch_per_image,
        positive_fraction=0.5,
        pre_nms_top_n={"training": cfg.rpn_pre_nms[0], "testing": cfg.rpn_pre_nms[1]},
        post_nms_top_n={"training": cfg.rpn_post_nms[0], "testing": cfg.rpn_post_nms[1]},
        nms_thresh=cfg.rpn_nms,
    )


def image_list(images: Tensor) -> ImageList:
    h, w = images.shape[-2:]
    return ImageList(images, [(int(h), int(w))] * images.shape[0])
