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
from torch.nn import functional as F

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
        -> (P,) logits.

        The score's first layer reads a pair's three vectors end to end, so it is the sum of
        what it makes of each: every part is projected once for each of its two roles and every
        tool once, and each pair sums its rows of them. A sample's 3 to 6 parts make 3 to 15
        pairs, each scored in both orders, so this multiplies 2.6 to 7 times less than the layer
        on every pair's concatenation (the fit's most of an epoch), with the same logits to
        float rounding."""
        first, hidden = self.score[0], self.score[0].out_features
        as_first, as_second, of_tool = first.weight.split(hidden, dim=1)
        a, b = pair_rows(pairs, owner, counts).unbind(1)
        roles = F.linear(self.part(parts), torch.cat([as_first, as_second]))
        leads, follows = roles.split(hidden, dim=1)
        tool_row = F.linear(self.tool(tool), of_tool, first.bias)[owner]
        rest = self.score[1:]
        orders = torch.cat(
            [rest(leads[a] + follows[b] + tool_row), rest(leads[b] + follows[a] + tool_row)], -1
        )
        return orders.logsumexp(-1)
