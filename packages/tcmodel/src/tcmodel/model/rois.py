"""Where each object is read from the features: square fixed-size RoIs (SR) or its box (OR).

SR keeps an object's size in its pooled features: a short handle and a long one fill a 200 px
square differently, whereas RoIAlign over the original box stretches both to 7x7 alike. The
paper's squares are pixels of its camera at its distance; ours are metres by default
(`sr_units`): a square of `sr_part_m` (`sr_tool_m`) at the depth of the table under the box
centre, so it means the same at any distance and resolution.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torchvision.ops import roi_align

from ..config import ModelConfig


class RoIs(nn.Module):
    """Boxes -> RoIs -> 7x7 RoIAlign features; `square` picks SR, else OR."""

    def __init__(self, cfg: ModelConfig, stride: int) -> None:
        super().__init__()
        self.square = cfg.rois == "square"
        self.part_side = cfg.sr_part * cfg.scale
        self.tool_side = cfg.sr_tool * cfg.scale
        self.metric = cfg.sr_units == "metres"
        self.part_metres, self.tool_metres = cfg.sr_part_m, cfg.sr_tool_m
        self.output_size = cfg.roi_size
        self.spatial_scale = 1.0 / stride

    def regions(self, boxes: Tensor, kind: str, scale: Tensor | None = None) -> Tensor:
        """(N, 4) boxes -> (N, 4) RoIs: squares about the box centres for SR, the boxes for OR.
        With metric squares, `scale` (N,) is each box's pixels per metre at its depth."""
        if not self.square:
            return boxes
        if self.metric:
            if scale is None:
                raise ValueError("metric square RoIs need each box's pixels per metre (views)")
            metres = self.tool_metres if kind == "tool" else self.part_metres
            side = (scale * metres)[:, None]
        else:
            side = torch.full_like(
                boxes[:, :1], self.tool_side if kind == "tool" else self.part_side
            )
        c = (boxes[:, :2] + boxes[:, 2:]) / 2
        return torch.cat([c - side / 2, c + side / 2], dim=1)

    def forward(
        self,
        features: Tensor,
        boxes: list[Tensor],
        kind: str,
        scales: list[Tensor] | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Pooled (sum N, C, 7, 7) features and the (sum N, 4) RoIs they were read from;
        `scales`: per image, each box's pixels per metre (metric squares only)."""
        regions = [
            self.regions(b, kind, None if scales is None else s)
            for b, s in zip(boxes, scales or [None] * len(boxes), strict=True)
        ]
        pooled = roi_align(
            features,
            regions,
            output_size=self.output_size,
            spatial_scale=self.spatial_scale,
            sampling_ratio=2,
            aligned=True,
        )
        return pooled, torch.cat(regions)
