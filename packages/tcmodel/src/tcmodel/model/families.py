"""Which tool each object comes from, and a pair's fitness from whether its parts are the tool's.

The target's two parts are always cut from the reference tool, so they are of its family; of the
parts the pair choice takes in a target part's place, two in five are parts of tools of other
families or primitive blocks (docs/model.md, "The pairs' family term"), which the sizes and the
outline from above do not reject. Every sample's labels name each object's family, so each
object's family is learned per object (tens of thousands of labels where the pair choice has one
per sample) from its shape vector and sizes, and a pair gains `weight` times the log-probability
that each of its parts is of the tool's family: one number per part, too little to learn the
training samples' pairs by heart.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from .pairs import pair_rows

FAMILY_HIDDEN = 256
FAMILY_DROPOUT = 0.2
UNKNOWN = -1  # a label's family that the model was not built with: no family loss


class FamilyClassifier(nn.Module):
    """An object's shape vector (normalised, its scale is the branch's) and sizes -> logits over
    the families."""

    def __init__(self, dim: int, sizes: int, families: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(
            nn.Linear(dim + sizes, FAMILY_HIDDEN),
            nn.ReLU(inplace=True),
            nn.Dropout(FAMILY_DROPOUT),
            nn.Linear(FAMILY_HIDDEN, families),
        )

    def forward(self, embedding: Tensor, sizes: Tensor) -> Tensor:
        return self.mlp(torch.cat([self.norm(embedding), sizes], 1))


class FamilyPairs(nn.Module):
    """Per-object shape vectors and sizes -> each object's family logits, and one logit per
    pair: `weight` x (log P(a is the tool's family) + log P(b is)). The probabilities are
    detached there, so the classifiers learn families from the family loss alone and the pair
    loss learns only how much to trust them; `detach=False` lets the pair loss train them too,
    which learned the training samples' pairs by heart (docs/model.md), and is kept to measure
    it again."""

    def __init__(self, dim: int, sizes: int, families: int, detach: bool = True) -> None:
        super().__init__()
        self.detach = detach
        self.part = FamilyClassifier(dim, sizes, families)
        self.tool = FamilyClassifier(dim, sizes, families)
        self.weight = nn.Parameter(torch.tensor(1.0))

    def forward(
        self,
        part_embedding: Tensor,
        part_sizes: Tensor,
        tool_embedding: Tensor,
        tool_sizes: Tensor,
        pairs: Tensor,
        owner: Tensor,
        counts: list[int],
    ) -> tuple[Tensor, Tensor, Tensor]:
        """parts (sum counts, ·), tool (B, ·); pairs (P, 2), owner (P,) -> (P,) logits, the
        parts' (sum counts, F) and the tools' (B, F) family logits."""
        part_logits = self.part(part_embedding, part_sizes)
        tool_logits = self.tool(tool_embedding, tool_sizes)
        read = (
            (part_logits.detach(), tool_logits.detach())
            if self.detach
            else (part_logits, tool_logits)
        )
        log_same = same_family(*read, counts).log()
        pair = log_same[pair_rows(pairs, owner, counts)].sum(1)
        return self.weight * pair, part_logits, tool_logits


def same_family(part_logits: Tensor, tool_logits: Tensor, counts: list[int]) -> Tensor:
    """(N,) each part's probability of being of its sample's tool's family (at least 1e-6)."""
    repeats = torch.tensor(counts, device=tool_logits.device)
    tool = tool_logits.softmax(1).repeat_interleave(repeats, 0)
    return (part_logits.softmax(1) * tool).sum(1).clamp(min=1e-6)


def family_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """Cross-entropy over the objects with a known family (0 if none)."""
    known = labels != UNKNOWN
    if not bool(known.any()):
        return logits.sum() * 0.0
    return F.cross_entropy(logits[known], labels[known])
