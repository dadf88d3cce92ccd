"""The shared trunk (ResNet stem to layer3) and the layer4 that compresses each pair's features.

`paper` uses torchvision's ResNet-101 with a one-channel stem; the CPU presets use the same
blocks with fewer channels, so the variants and the code path are the same at every size.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn
from torchvision.models import resnet101
from torchvision.models.resnet import BasicBlock, Bottleneck, conv1x1

from ..config import ModelConfig

NormLayer = Callable[[int], nn.Module]


def norm_layer(kind: str) -> NormLayer:
    """GroupNorm keeps from-scratch training stable at the batch sizes of 1-4 used here."""
    if kind == "batch":
        return nn.BatchNorm2d
    return lambda c: nn.GroupNorm(min(32, max(1, c // 4)), c)


def make_layer(
    block: type[BasicBlock | Bottleneck],
    inplanes: int,
    planes: int,
    blocks: int,
    stride: int,
    norm: NormLayer,
) -> nn.Sequential:
    """torchvision's ResNet._make_layer, free of the ResNet object, so inplanes can be anything."""
    downsample = None
    if stride != 1 or inplanes != planes * block.expansion:
        downsample = nn.Sequential(
            conv1x1(inplanes, planes * block.expansion, stride), norm(planes * block.expansion)
        )
    layers: list[nn.Module] = [block(inplanes, planes, stride, downsample, norm_layer=norm)]
    layers += [block(planes * block.expansion, planes, norm_layer=norm) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class Trunk(nn.Module):
    """Stem + layer1..3 over one-channel depth; the outputs of all three feed the FPN
    (`pyramid.py`), which feeds the RPN, the box stage and the RoIs."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        norm = norm_layer(cfg.norm)
        if cfg.backbone == "resnet101":
            net = resnet101(weights=None, norm_layer=norm)
            net.conv1 = nn.Conv2d(1, 64, kernel_size=7, stride=2, padding=3, bias=False)
            self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
            self.layer1, self.layer2, self.layer3 = net.layer1, net.layer2, net.layer3
            self.level_channels = [256, 512, 1024]
        else:
            w0, (w1, w2, w3, _) = cfg.stem_width, cfg.widths
            b1, b2, b3, _ = cfg.blocks
            self.stem = nn.Sequential(
                nn.Conv2d(1, w0, kernel_size=7, stride=2, padding=3, bias=False),
                norm(w0),
                nn.ReLU(inplace=True),
                nn.MaxPool2d(kernel_size=3, stride=2, padding=1),
            )
            self.layer1 = make_layer(BasicBlock, w0, w1, b1, 1, norm)
            self.layer2 = make_layer(BasicBlock, w1, w2, b2, 2, norm)
            self.layer3 = make_layer(BasicBlock, w2, w3, b3, cfg.layer3_stride, norm)
            self.level_channels = [w1, w2, w3]
        self.out_channels = self.level_channels[-1]
        self.strides = [4, 8, 8 * (cfg.layer3_stride if cfg.backbone == "mini" else 2)]
        self.stride = self.strides[-1]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The outputs of layer1, layer2 and layer3."""
        c1 = self.layer1(self.stem(x))
        c2 = self.layer2(c1)
        return [c1, c2, self.layer3(c2)]


class PairLayer4(nn.Module):
    """ResNet layer4 over [part i; part j; tool] RoI features, pooled to one vector per pair."""

    def __init__(self, cfg: ModelConfig, trunk_channels: int) -> None:
        super().__init__()
        norm = norm_layer(cfg.norm)
        if cfg.backbone == "resnet101":
            self.layer4 = make_layer(Bottleneck, 3 * trunk_channels, 512, 3, 2, norm)
            self.out_features = 2048
        else:
            self.layer4 = make_layer(
                BasicBlock, 3 * trunk_channels, cfg.widths[3], cfg.blocks[3], 2, norm
            )
            self.out_features = cfg.widths[3]
        self.pool = nn.AdaptiveAvgPool2d(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pool(self.layer4(x)).flatten(1)
