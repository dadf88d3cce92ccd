"""Attach points found where they show: per class, a heatmap over the second look's cells whose
expectation (a soft argmax) is the point's (x, y) in the crop.

A flattened 6x6 vector read by linear layers places a point to about two centimetres after
16,000 samples (`bench/geometry/where_wrong.py`); the joint is an end of the part, a feature the
map shows at its own resolution. The heatmaps are made at 24x24 from the 24x24 features (where
the ends are) plus the 6x6 ones brought up to that size (which end is the cut, for this part:
they see the whole crop), with the cells' coordinates as two more channels so that a heatmap can
prefer one side of the crop, as the class it belongs to says.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .trunk import norm_layer


class AttachMaps(nn.Module):
    """(24x24, 6x6) feature maps of a `CropNet` -> (N, points, 2) (x, y) in crop sides, the
    crop's centre at 0, x along its columns and y along its rows, as `table.top_down` lays
    them."""

    def __init__(self, fine: int, coarse: int, points: int, cells: int, norm: str) -> None:
        super().__init__()
        width = fine
        self.cells = cells
        self.lateral = nn.Conv2d(fine, width, 1)
        self.top = nn.Conv2d(coarse, width, 1)
        self.mix = nn.Sequential(
            nn.Conv2d(width + 2, width, 3, 1, 1, bias=False),
            norm_layer(norm)(width),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, points, 1),
        )
        with torch.no_grad():  # start flat: every point at the crop's centre
            self.mix[-1].weight.mul_(0.01)
            self.mix[-1].bias.zero_()

    def centres(self, size: int, like: Tensor) -> Tensor:
        """(size,) crop-side coordinates of the feature cells' centres: a cell of a map
        `size` a side sits over input cell stride * j (3x3 convolutions, stride 2, padding 1)."""
        stride = self.cells // size
        j = torch.arange(size, device=like.device, dtype=like.dtype)
        return (stride * j + 0.5) / self.cells - 0.5

    def forward(self, fine: Tensor, coarse: Tensor) -> Tensor:
        n, _, size, _ = fine.shape
        c = self.centres(size, fine)
        grid = torch.stack(torch.meshgrid(c, c, indexing="xy"))  # (2, size, size): x, y
        x = self.lateral(fine) + F.interpolate(self.top(coarse), size=(size, size))
        logits = self.mix(torch.cat([x, grid.expand(n, -1, -1, -1)], 1)).flatten(2)
        weights = logits.softmax(-1)  # (N, points, size * size)
        return weights @ grid.flatten(1).T
