"""The fully connected gated graph network over pairs: the paper's equations (1) to (4).

Whether a pair is the best depends on the other pairs on the table, so every pair (node) hears
every other pair of the same sample for T steps. `NoRelation` is the TC-RCNN ablation: the heads
read the pair feature directly.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..config import ModelConfig


class GGNN(nn.Module):
    """Equations (1)-(4): h0 = relu(W phi); x_i = sum_{j != i} (W_a h_j + b_a);
    h = GRU(x, h) for T steps; p = relu(W_p [h0; hT])."""

    def __init__(
        self, in_features: int, hidden: int, steps: int = 5, aggregate: str = "sum"
    ) -> None:
        super().__init__()
        self.init = nn.Linear(in_features, hidden)
        self.aggregator = nn.Linear(hidden, hidden)
        self.gru = nn.GRUCell(hidden, hidden)
        self.fuse = nn.Linear(2 * hidden, hidden)
        self.steps = steps
        self.mean = aggregate == "mean"
        self.out_features = hidden

    def forward(self, phi: Tensor, owner: Tensor) -> Tensor:
        """phi: (P, D) pair features; owner: (P,) sample of each pair. Returns (P, hidden)."""
        h0 = F.relu(self.init(phi))
        n_samples = int(owner.max()) + 1 if owner.numel() else 0
        others = torch.bincount(owner, minlength=n_samples)[owner].to(phi.dtype) - 1  # (P,)
        h = h0
        for _ in range(self.steps):
            # sum_{j != i} (W_a h_j + b_a) = W_a (sum_j h_j - h_i) + (n - 1) b_a, per sample
            total = torch.zeros((n_samples, h.shape[1]), dtype=h.dtype, device=h.device)
            total = total.index_add(0, owner, h)
            rest = total[owner] - h
            x = F.linear(rest, self.aggregator.weight) + others[:, None] * self.aggregator.bias
            if self.mean:
                x = x / others.clamp(min=1)[:, None]
            h = self.gru(x, h)
        return F.relu(self.fuse(torch.cat([h0, h], dim=1)))


class NoRelation(nn.Module):
    """TC-RCNN: each pair is judged on its own feature."""

    def __init__(self, in_features: int) -> None:
        super().__init__()
        self.out_features = in_features

    def forward(self, phi: Tensor, owner: Tensor) -> Tensor:
        return phi


def build_relation(cfg: ModelConfig, in_features: int) -> nn.Module:
    if cfg.relation == "ggnn":
        return GGNN(in_features, cfg.hidden, cfg.ggnn_steps, cfg.aggregate)
    return NoRelation(in_features)
