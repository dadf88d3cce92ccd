"""The trunk's levels as the named feature maps the RPN and the box stage read, and the one map
the pair branch reads.

With `features="fpn"`, torchvision's `FeaturePyramidNetwork` on layer1..3 (strides 4, 8, 16):
parts are 20-70 px at the small preset's 256 px width, a few cells of layer3's stride-16 map,
and the long thin ones narrower than one; the stride-4 and stride-8 levels, given layer3's
context by the top-down path, are where they can be found. The pair branch reads the stride-8
level. With `features="single"` (checkpoints from before the FPN) all of them read layer3.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.ops import FeaturePyramidNetwork

from ..config import ModelConfig
from .trunk import Trunk, norm_layer

PAIR_LEVEL = 1  # the stride-8 level: the SR squares (80 / 120 px at 256 wide) are 10-15 cells


class Pyramid(nn.Module):
    """[layer1, layer2, layer3] -> {"0", "1", "2"} FPN maps (or {"0": layer3} when single)."""

    def __init__(self, cfg: ModelConfig, trunk: Trunk) -> None:
        super().__init__()
        self.fpn: FeaturePyramidNetwork | None = None
        if cfg.features == "fpn":
            self.fpn = FeaturePyramidNetwork(
                trunk.level_channels, cfg.fpn_channels, norm_layer=norm_layer(cfg.norm)
            )
            self.names = [str(k) for k in range(len(trunk.strides))]
            self.strides = list(trunk.strides)
            self.out_channels = cfg.fpn_channels
            self.pair_level = self.names[PAIR_LEVEL]
            self.pair_stride = trunk.strides[PAIR_LEVEL]
        else:
            self.names, self.strides = ["0"], [trunk.stride]
            self.out_channels = trunk.out_channels
            self.pair_level, self.pair_stride = "0", trunk.stride

    def forward(self, levels: list[Tensor], pair_only: bool = False) -> dict[str, Tensor]:
        """The FPN's own top-down pass (its blocks, its order), with each coarser map brought up
        by `upsample`. `pair_only` stops the pass at the pair branch's level: on the labels'
        boxes nothing reads the finer levels, whose convolutions are the FPN's largest."""
        if self.fpn is None:
            return {"0": levels[-1]}
        inner, outer = self.fpn.inner_blocks, self.fpn.layer_blocks
        last = inner[-1](levels[-1])
        results = [outer[-1](last)]
        finest = PAIR_LEVEL if pair_only else 0
        for k in range(len(levels) - 2, finest - 1, -1):
            lateral = inner[k](levels[k])
            last = lateral + upsample(last, lateral.shape[-2:])
            results.insert(0, outer[k](last))
        return OrderedDict(zip(self.names[finest:], results, strict=True))


def upsample(x: Tensor, size: tuple[int, ...]) -> Tensor:
    """Nearest-neighbour resize of (B, C, h, w) maps to `size`. Without a gradient to track (a
    prediction) and where it is exactly twice the size, each cell repeated 2 x 2: the same values
    as `F.interpolate(mode="nearest")` at a third of its time on a CPU (2.4 against 0.8 ms for
    the small preset's stride-8 maps). Training keeps `F.interpolate`: the repeat's backward sums
    the gradients in another order (2e-7 of their largest apart), and a run would no longer be
    the bytes it was."""
    b, c, h, w = x.shape
    if not torch.is_grad_enabled() and tuple(size) == (2 * h, 2 * w):
        return x[:, :, :, None, :, None].expand(b, c, h, 2, w, 2).reshape(b, c, 2 * h, 2 * w)
    return F.interpolate(x, size=size, mode="nearest")
