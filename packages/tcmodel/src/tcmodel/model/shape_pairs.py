"""A pair's fitness from what its two parts and the tool look like, in metres.

The table-frame geometry branch's second look reads each object as a top-down height map of a
fixed metric side turned onto its heading, so its hidden vector holds the object's length, width
and height and where along it the mass lies. Whether two parts rebuild a tool is largely a matter
of those (the candidates are the tool's own parts rescaled by 0.8-1.2, rescaled copies, a second
cut, parts of other tools), and the trunk's RoI features, of a depth image normalised per crop,
hold them poorly. Either part may take either role, so the score is a soft maximum over both
orders.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .pairs import pair_rows


class ShapePairs(nn.Module):
    """Per-object shape vectors -> one fitness logit per pair, added to the pair branch's."""

    def __init__(self, dim: int, hidden: int = 128) -> None:
        super().__init__()
        self.part = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(inplace=True))
        self.tool = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(inplace=True))
        self.score = nn.Sequential(
            nn.Linear(3 * hidden, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1)
        )

    def forward(
        self, parts: Tensor, tool: Tensor, pairs: Tensor, owner: Tensor, counts: list[int]
    ) -> Tensor:
        """parts (sum counts, D), tool (B, D); pairs (P, 2), owner (P,) from enumerate_pairs
        -> (P,) logits."""
        a, b = self.part(parts)[pair_rows(pairs, owner, counts)].unbind(1)
        t = self.tool(tool)[owner]
        orders = torch.cat(
            [self.score(torch.cat([a, b, t], -1)), self.score(torch.cat([b, a, t], -1))], -1
        )
        return orders.logsumexp(-1)
