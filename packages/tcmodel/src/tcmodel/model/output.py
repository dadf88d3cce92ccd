"""What one forward of the model produces: the type the losses, the predictor and the metrics
read, kept apart from the model so that none of them imports the model to know it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

if TYPE_CHECKING:
    from .geometry import ObjectGeometry


@dataclass
class TCOutput:
    """Everything one forward produces, in input pixels; pairs are listed sample after sample."""

    tool_boxes: list[Tensor]  # per sample (1, 4)
    part_boxes: list[Tensor]  # per sample (n, 4): the candidate parts the pairs index
    tool_scores: list[Tensor] | None  # detection scores, None when ground-truth boxes were used
    part_scores: list[Tensor] | None
    pairs: Tensor  # (P, 2) part indices within the sample, i < j
    owner: Tensor  # (P,) sample of each pair
    logits: Tensor  # (P,)
    scores: Tensor  # (P,) softmax of the logits over the pairs of one sample
    attach_uv: Tensor  # (P, 2, 2) pixels (u, v) of the attach point of part i and part j
    attach_scale: Tensor  # (P, 2, 2) RoI width, height of each part: the unit of the regression
    quaternions: Tensor  # (P, 2, 4) unit (x, y, z, w), camera frame
    # (P, 2, 3) camera-frame attach points, metres, where the geometry branch gives them in 3D
    attach_xyz: Tensor | None = None
    objects: ObjectGeometry | None = None  # the geometry branch's per-object outputs, if any
    # the family term's logits over `ModelConfig.families`: (sum n, F) parts, (B, F) tools
    part_families: Tensor | None = None
    tool_families: Tensor | None = None
    losses: dict[str, Tensor] = field(default_factory=dict)

    def sample(self, s: int) -> dict[str, Any]:
        """The outputs of sample s, detached, on the CPU."""
        m = self.owner == s
        out = {
            "tool_box": self.tool_boxes[s].detach().cpu(),
            "part_boxes": self.part_boxes[s].detach().cpu(),
            "pairs": self.pairs[m].cpu(),
            "scores": self.scores[m].detach().cpu(),
            "attach_uv": self.attach_uv[m].detach().cpu(),
            "quaternions": self.quaternions[m].detach().cpu(),
        }
        if self.attach_xyz is not None:
            out["attach_xyz"] = self.attach_xyz[m].detach().cpu()
        if self.part_families is not None and self.tool_families is not None:
            first = sum(len(b) for b in self.part_boxes[:s])
            parts = self.part_families[first : first + len(self.part_boxes[s])]
            out["families"] = torch.cat([self.tool_families[s : s + 1], parts]).detach().cpu()
        if self.part_scores is not None and self.tool_scores is not None:
            out["part_scores"] = self.part_scores[s].detach().cpu()
            out["tool_score"] = self.tool_scores[s].detach().cpu()
        return out
