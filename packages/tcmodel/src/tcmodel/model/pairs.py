"""Pair features: every unordered pair (i, j), i < j, of one sample's parts, with its tool.

Each pair's feature is [part i; part j; tool] RoI features stacked on channels and passed through
layer4 (the paper's Fig. 3). Pairs are listed sample after sample, (0,1), (0,2), ..., (1,2), ...:
the same order as the dataset's pair labels, so outputs and targets line up without a lookup.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..config import ModelConfig
from .trunk import PairLayer4


def enumerate_pairs(counts: list[int], device: torch.device | None = None) -> tuple[Tensor, Tensor]:
    """(P, 2) part indices within each sample, i < j, and the (P,) sample each pair belongs to."""
    pairs, owner = [], []
    for s, n in enumerate(counts):
        ij = torch.triu_indices(n, n, offset=1, device=device).T
        pairs.append(ij)
        owner.append(torch.full((ij.shape[0],), s, dtype=torch.long, device=device))
    if not pairs:
        return torch.zeros((0, 2), dtype=torch.long), torch.zeros((0,), dtype=torch.long)
    return torch.cat(pairs), torch.cat(owner)


def segment_starts(lengths: Tensor) -> Tensor:
    """(N + 1,) where each of N segments of these lengths begins, and the total last."""
    return torch.cat([lengths.new_zeros(1), lengths.cumsum(0)])


def pair_rows(pairs: Tensor, owner: Tensor, counts: list[int]) -> Tensor:
    """(P, 2) rows, in the samples' parts concatenated, of each pair's two parts."""
    first = segment_starts(torch.tensor(counts, dtype=torch.long, device=pairs.device))[:-1]
    return first[owner][:, None] + pairs


class PairFeatures(nn.Module):
    """Pooled part and tool features -> one vector per pair (phi(p_i) in equation (1))."""

    def __init__(self, cfg: ModelConfig, trunk_channels: int) -> None:
        super().__init__()
        self.layer4 = PairLayer4(cfg, trunk_channels)
        self.out_features = self.layer4.out_features

    def forward(
        self, parts: Tensor, tool: Tensor, counts: list[int], pairs: Tensor, owner: Tensor
    ) -> Tensor:
        """parts: (sum counts, C, 7, 7); tool: (B, C, 7, 7); pairs, owner from enumerate_pairs."""
        first, second = pair_rows(pairs, owner, counts).unbind(1)
        stacked = torch.cat([parts[first], parts[second], tool[owner]], dim=1)
        return self.layer4(stacked)


def segment_log_softmax(x: Tensor, owner: Tensor) -> Tensor:
    """log_softmax of x over the entries that share an owner (the pairs of one sample)."""
    n = int(owner.max()) + 1 if owner.numel() else 0
    top = torch.full((n,), -torch.inf, dtype=x.dtype, device=x.device)
    top = top.scatter_reduce(0, owner, x.detach(), reduce="amax")
    z = x - top[owner]
    total = torch.zeros((n,), dtype=x.dtype, device=x.device).index_add(0, owner, z.exp())
    return z - total.log()[owner]
