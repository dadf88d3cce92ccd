"""The box stage of Faster R-CNN after the RPN: rescores and refines each proposal from its
7x7 RoIAlign features (class-agnostic: object or not).

The RPN alone scores a part's halves and a box around it nearly as high as the part, since the
anchors between its IoU thresholds are never taught either way; this stage, trained on proposals
at IoU 0.5, is what tells them apart (the paper's TC-RCNN is "a simple transfer of Faster-RCNN").
"""

from __future__ import annotations

import math

from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.ops import MultiScaleRoIAlign

from ..config import ModelConfig


def build_box_head(cfg: ModelConfig, in_channels: int, strides: list[int]) -> RoIHeads:
    """The box stage over feature maps of `strides` ("0", "1", ...). A box is pooled from the
    level whose anchor size is nearest its own (in log): torchvision's default mapping is for
    objects of 224 px at its 800 px inputs and would send all of ours to the finest level."""
    names = [str(k) for k in range(len(strides))]
    top = max(2.0, cfg.anchor_sizes[-1] * cfg.scale)  # the coarsest level's anchor size
    pool = MultiScaleRoIAlign(
        featmap_names=names,
        output_size=cfg.roi_size,
        sampling_ratio=cfg.box_sampling,
        canonical_scale=max(1, round(top / math.sqrt(2))),
        canonical_level=round(math.log2(strides[-1])),
    )
    head = TwoMLPHead(in_channels * cfg.roi_size**2, cfg.box_hidden)
    return RoIHeads(
        pool,
        head,
        FastRCNNPredictor(cfg.box_hidden, 2),
        fg_iou_thresh=0.5,
        bg_iou_thresh=0.5,
        batch_size_per_image=cfg.box_batch_per_image,
        positive_fraction=0.25,
        bbox_reg_weights=None,
        score_thresh=0.05,
        nms_thresh=0.5,
        detections_per_img=cfg.rpn_post_nms[1],
    )
