"""Training losses of the pair branch (the RPN and the box stage bring their own two each).

- fitness: a softmax cross-entropy over all pairs of one sample with the target pair as the
  class, because which pair is best depends on the others on the table, not on a pair alone;
- attach: L1 on the attach points in units of each part's RoI, only on pairs with fitness > 0;
- quaternion: L1 to the nearer of q and -q (both are the same rotation), same pairs.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .output import TCOutput
from .pairs import segment_log_softmax


def quaternion_l1(pred: Tensor, target: Tensor) -> Tensor:
    """(..., 4) -> (...) mean absolute component error to the nearer of target and -target."""
    plus = (pred - target).abs().mean(-1)
    minus = (pred + target).abs().mean(-1)
    return torch.minimum(plus, minus)


def fitness_loss(log_scores: Tensor, target_rows: Tensor) -> Tensor:
    """Mean over samples of -log softmax(target pair), the softmax taken within each sample."""
    return -log_scores[target_rows].mean()


class Criterion(nn.Module):
    """Pair-branch losses from a `TCOutput` computed on ground-truth boxes."""

    def __init__(self, fitness: float = 1.0, attach: float = 1.0, quaternion: float = 1.0) -> None:
        super().__init__()
        self.weights = {"fitness": fitness, "attach": attach, "quaternion": quaternion}

    def forward(self, out: TCOutput, targets: list[dict[str, Tensor]]) -> dict[str, Tensor]:
        counts = torch.bincount(out.owner, minlength=len(targets))
        first = torch.cat([counts.new_zeros(1), counts.cumsum(0)[:-1]])
        for s, t in enumerate(targets):
            if len(t["fitness"]) != int(counts[s]):
                raise ValueError(
                    f"sample {s} has {len(t['fitness'])} pair labels for {int(counts[s])} pairs"
                )
        target_rows = first + torch.stack([t["target"] for t in targets]).to(first.device)
        log_scores = segment_log_softmax(out.logits, out.owner)
        losses = {"fitness": fitness_loss(log_scores, target_rows)}

        geometry = torch.cat([t["geometry"] for t in targets])
        if bool(geometry.any()):
            uv = torch.cat([t["attach_uv"] for t in targets])[geometry]
            q = torch.cat([t["quaternions"] for t in targets])[geometry]
            err = (out.attach_uv[geometry] - uv).abs() / out.attach_scale[geometry]
            losses["attach"] = err.mean()
            losses["quaternion"] = quaternion_l1(out.quaternions[geometry], q).mean()
        else:  # keep every head in the graph so DDP sees the same parameters on every rank
            zero = (out.attach_uv.sum() + out.quaternions.sum()) * 0.0
            losses["attach"] = zero
            losses["quaternion"] = zero
        return {k: v * self.weights[k] for k, v in losses.items()}
