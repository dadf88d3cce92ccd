"""The linear heads on each pair's feature: fitness, and (`geometry=True`, the paper's heads) two
attach points and two quaternions; with the geometry branch (model/geometry.py) only fitness.

Attach points are regressed relative to each part's RoI (offset from the box centre in units of
the RoI side), so the same output means the same place on a part wherever it lies.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn


@dataclass
class PairOutputs:
    """Raw head outputs for P pairs."""

    logits: Tensor  # (P,) fitness logits; softmax within a sample gives the scores
    attach: Tensor | None  # (P, 2, 2) attach point offsets, RoI-relative
    quaternions: Tensor | None  # (P, 2, 4) unit (x, y, z, w)


class Heads(nn.Module):
    def __init__(self, in_features: int, geometry: bool = True) -> None:
        super().__init__()
        self.fitness = nn.Linear(in_features, 1)
        self.geometry = geometry
        if not geometry:
            return
        self.attach = nn.Linear(in_features, 4)
        self.quaternion = nn.Linear(in_features, 8)
        nn.init.zeros_(self.attach.weight)
        nn.init.zeros_(self.attach.bias)
        with torch.no_grad():  # start at the identity rotation, not at a random one
            self.quaternion.weight.mul_(0.1)
            self.quaternion.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 1.0] * 2))

    def forward(self, x: Tensor) -> PairOutputs:
        if not self.geometry:
            return PairOutputs(self.fitness(x).squeeze(1), None, None)
        q = F.normalize(self.quaternion(x).view(-1, 2, 4), dim=-1)
        return PairOutputs(self.fitness(x).squeeze(1), self.attach(x).view(-1, 2, 2), q)
