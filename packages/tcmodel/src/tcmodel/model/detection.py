"""The RPN and the box stage over a batch of images, with one set of heads for the tool images
and another for the parts images (`detector_heads="split"`), or one set for both ("shared",
checkpoints from before).

Why two: the target pair's parts are pieces of the tool. In the tool image a box about the
handle alone is a negative (IoU < 0.5 with the tool's box); in the parts image the same handle,
lying on its own, is a positive. Shared heads were taught both: on 16 generated samples they
scored the target parts lower than the other parts (mean box score 0.31 against 0.69 for the
single-level model, 0.79 against 0.87 with the FPN), and a missed target part was every failed
sample's reason. The trunk and the FPN stay shared.
"""

from __future__ import annotations

from torch import Tensor, nn

from .rpn import image_list

Heads = tuple[nn.Module, nn.Module]  # (ScoredRPN, RoIHeads)


def box_targets(boxes: list[Tensor]) -> list[dict[str, Tensor]]:
    """Class-agnostic detection targets (label 1: an object) for torchvision's heads."""
    return [{"boxes": b, "labels": b.new_ones(len(b)).long()} for b in boxes]


def propose_and_detect(
    heads: list[Heads],
    images: Tensor,
    levels: dict[str, Tensor],
    targets: list[dict[str, Tensor]] | None,
    training: bool,
) -> tuple[list[Tensor], list[Tensor], list[dict[str, Tensor]], dict[str, Tensor]]:
    """(proposals, objectness, detections, losses) of every image, in the batch's order.

    `heads` is [(rpn, box_head)] for all images, or [tool's, parts'] for the two halves of the
    batch (the tool images first); the losses of the two are summed, each a detector's own."""
    per = images.shape[0] // len(heads)
    proposals: list[Tensor] = []
    objectness: list[Tensor] = []
    detections: list[dict[str, Tensor]] = []
    losses: dict[str, Tensor] = {}
    for k, (rpn, box_head) in enumerate(heads):
        part = slice(k * per, (k + 1) * per)
        these = image_list(images[part])
        level = {name: v[part] for name, v in levels.items()}
        want = targets[part] if targets is not None else None
        boxes, scores, rpn_losses = rpn(these, level, want)
        found, box_losses = box_head(level, boxes, these.image_sizes, want if training else None)
        step = dict(rpn_losses)
        if box_losses:
            step["box_class"] = box_losses["loss_classifier"]
            step["box_reg"] = box_losses["loss_box_reg"]
        for name, v in step.items():
            losses[name] = losses[name] + v if name in losses else v
        proposals += boxes
        objectness += scores
        detections += found
    return proposals, objectness, detections, losses
