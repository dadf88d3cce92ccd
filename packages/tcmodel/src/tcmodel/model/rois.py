"""Where each object is read from the features: square fixed-size RoIs (SR) or its box (OR).

SR keeps an object's size in its pooled features: a short handle and a long one fill a 200 px
square differently, whereas RoIAlign over the original box stretches both to 7x7 alike.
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
        self.output_size = cfg.roi_size
        self.spatial_scale = 1.0 / stride

    def regions(self, boxes: Tensor, kind: str) -> Tensor:
        """(N, 4) boxes -> (N, 4) RoIs: squares about the box centres for SR, the boxes for OR."""
        if not self.square:
            return boxes
        side = self.tool_side if kind == "tool" else self.part_side
        c = (boxes[:, :2] + boxes[:, 2:]) / 2
        return torch.cat([c - side / 2, c + side / 2], dim=1)

    def forward(self, features: Tensor, boxes: list[Tensor], kind: str) -> tuple[Tensor, Tensor]:
        """Pooled (sum N, C, 7, 7) features and the (sum N, 4) RoIs they were read from."""
        regions = [self.regions(b, kind) for b in boxes]
        pooled = roi_align(
            features,
            regions,
            output_size=self.output_size,
            spatial_scale=self.spatial_scale,
            sampling_ratio=2,
            aligned=True,
        )
        return pooled, torch.cat(regions)
