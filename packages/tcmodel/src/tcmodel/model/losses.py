"""Training losses of the pair branch (the RPN and the box stage bring their own two each).

- fitness: a softmax cross-entropy over all pairs of one sample with the target pair as the
  class, because which pair is best depends on the others on the table, not on a pair alone;
- attach: L1 on the attach points in units of each part's RoI, only on pairs with fitness > 0;
- quaternion: L1 to the nearer of q and -q (both are the same rotation), same pairs;
- family (with the pairs' family term): the cross-entropy of each object's family, over the
  objects whose family the model knows (not the detector's false boxes).

A symmetric part or tool has several labels that build the same tool (`tcmodel.symmetry`); the
targets list them, padded, and both geometry losses are taken to the nearest of them: for each
tool turn, each part's nearest equivalent (attach point and rotation together), then the tool
turn with the least sum over the two parts. Without a symmetry there is one, the label.

With the geometry branch (model/geometry.py) the geometry losses are per object instead, on every
part that is in a pair with fitness > 0 (its labels are the same in all of them) and on the tool:
- attach: L1 in units of the crop side to the nearest equivalent, jointly with the rotation;
- quaternion: the chordal distance ||R - R'||_F of each part's rotation to that equivalent's,
  plus the tool's to the nearest of its turns, plus the cross-entropy of the scores that pick
  the object's hypothesis (winner-takes-all over the branch's several answers).
A symmetry then costs one minimum per object, not one over the product of both parts' and the
tool's equivalents.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .families import family_loss
from .geometry import ObjectGeometry
from .output import TCOutput
from .pairs import segment_log_softmax
from .rotations import quaternion_to_matrix
from .table_geometry import table_losses


def quaternion_l1(pred: Tensor, target: Tensor) -> Tensor:
    """(..., 4) -> (...) mean absolute component error to the nearer of target and -target."""
    plus = (pred - target).abs().mean(-1)
    minus = (pred + target).abs().mean(-1)
    return torch.minimum(plus, minus)


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product of (..., 4) (x, y, z, w) quaternions, broadcast."""
    x1, y1, z1, w1 = a.unbind(-1)
    x2, y2, z2, w2 = b.unbind(-1)
    return torch.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        -1,
    )


def pad_cat(tensors: list[Tensor], dim: int, value: float | bool) -> Tensor:
    """Tensors padded with `value` along `dim` to the longest, concatenated along dim 0."""
    n = max(t.shape[dim] for t in tensors)
    out = []
    for t in tensors:
        shape = list(t.shape)
        shape[dim] = n - t.shape[dim]
        out.append(torch.cat([t, t.new_full(shape, value)], dim))
    return torch.cat(out)


def geometry_losses(
    uv: Tensor,
    scale: Tensor,
    q: Tensor,
    equiv_uv: Tensor,
    equiv_q: Tensor,
    equiv_valid: Tensor,
    turns: Tensor,
    turns_valid: Tensor,
    weights: tuple[float, float] = (1.0, 1.0),
) -> tuple[Tensor, Tensor]:
    """(attach, quaternion) losses of P pairs to their nearest equivalent labels.

    uv, scale: (P, 2, 2) predicted attach points and RoI sides; q: (P, 2, 4). equiv_uv, equiv_q,
    equiv_valid: (P, 2, E, ...) each part's equivalents under its own turns; turns, turns_valid:
    (P, G, ...) the tool's turns, left factors of both parts' quaternions.
    """
    with torch.no_grad():  # which label is nearest: the labels carry no gradient, the choice none
        labels_q = quat_mul(turns[:, :, None, None], equiv_q[:, None])  # (P, G, 2, E, 4)
        attach = ((uv[:, :, None] - equiv_uv).abs() / scale[:, :, None]).mean(-1)  # (P, 2, E)
        cost = weights[0] * attach[:, None] + weights[1] * quaternion_l1(
            q[:, None, :, None], labels_q
        )
        cost = cost.masked_fill(~(equiv_valid[:, None] & turns_valid[:, :, None, None]), torch.inf)
        part_cost, e = cost.min(-1)  # (P, G, 2)
        g = part_cost.sum(-1).argmin(-1)  # (P,)
    rows = torch.arange(len(g), device=g.device)[:, None]
    m = torch.arange(2, device=g.device)[None]
    e = e[rows[:, 0], g]  # (P, 2)
    target_uv = equiv_uv[rows, m, e]
    target_q = labels_q[rows, g[:, None], m, e]
    attach_loss = ((uv - target_uv).abs() / scale).mean()
    return attach_loss, quaternion_l1(q, target_q).mean()


def nearest_hypothesis(cost: Tensor) -> tuple[Tensor, Tensor]:
    """(n, K, E) costs (inf where not a label) -> for each object the (hypothesis, label) pair
    of least cost."""
    per_k, e = cost.min(-1)
    k = per_k.argmin(-1)
    return k, e[torch.arange(len(k), device=k.device), k]


def object_losses(
    objects: ObjectGeometry,
    obj_uv: Tensor,
    obj_q: Tensor,
    obj_valid: Tensor,
    tool_q: Tensor,
    turns: Tensor,
    turns_valid: Tensor,
    attach_weight: float = 1.0,
) -> tuple[Tensor, Tensor]:
    """(attach, rotation) losses of the geometry branch's objects, winner-takes-all: for each
    object the hypothesis and equivalent label nearest each other are trained, and the
    hypotheses' scores learn (cross-entropy) to pick that hypothesis.

    obj_uv, obj_q, obj_valid: (N, E, ...) every part's equivalent attach points and orientations
    (a part with no valid one has no label and is left out); tool_q (B, 4) and its (B, G, 4)
    camera-frame turns T (equivalents T R_tool)."""
    parts, tool = objects.part_hypotheses, objects.tool_hypotheses
    if parts is None or tool is None or parts.uv is None:
        raise ValueError("object_losses needs the geometry branch's hypotheses")
    side = objects.part_side
    has = obj_valid.any(-1)
    r, uv, logits = parts.rotations[has], parts.uv[has], parts.logits[has]  # (n, K, ...)
    with torch.no_grad():
        labels = quaternion_to_matrix(obj_q[has])  # (n, E, 3, 3)
        chordal = (r[:, :, None] - labels[:, None]).flatten(-2).norm(dim=-1)  # (n, K, E)
        attach = (uv[:, :, None] - obj_uv[has][:, None]).abs().mean(-1) / side
        cost = (chordal + attach_weight * attach).masked_fill(~obj_valid[has][:, None], torch.inf)
        k, e = nearest_hypothesis(cost)
        tool_labels = quaternion_to_matrix(turns) @ quaternion_to_matrix(tool_q)[:, None]
        tool_cost = (tool.rotations[:, :, None] - tool_labels[:, None]).flatten(-2).norm(dim=-1)
        tk, tg = nearest_hypothesis(tool_cost.masked_fill(~turns_valid[:, None], torch.inf))
    tb = torch.arange(len(tk), device=tk.device)
    tool_loss = (tool.rotations[tb, tk] - tool_labels[tb, tg]).flatten(-2).norm(dim=-1).mean()
    tool_loss = tool_loss + F.cross_entropy(tool.logits, tk)
    if len(k) == 0:  # no part with a label: keep the part outputs in the graph for DDP
        zero = (parts.uv.sum() + parts.rotations.sum() + parts.logits.sum()) * 0.0
        return zero, tool_loss + zero
    rows = torch.arange(len(k), device=k.device)
    attach_loss = (uv[rows, k] - obj_uv[has][rows, e]).abs().mean() / side
    part_loss = (r[rows, k] - labels[rows, e]).flatten(-2).norm(dim=-1).mean()
    return attach_loss, part_loss + F.cross_entropy(logits, k) + tool_loss


def fitness_loss(log_scores: Tensor, target_rows: Tensor) -> Tensor:
    """Mean over samples of -log softmax(target pair), the softmax taken within each sample."""
    return -log_scores[target_rows].mean()


# what `Criterion` returns, by name (family only for a model with the family term)
PAIR_LOSSES = ("fitness", "attach", "quaternion", "family")


class Criterion(nn.Module):
    """Pair-branch losses from a `TCOutput` computed on ground-truth boxes."""

    def __init__(
        self,
        fitness: float = 1.0,
        attach: float = 1.0,
        quaternion: float = 1.0,
        family: float = 1.0,
    ) -> None:
        super().__init__()
        weights = (fitness, attach, quaternion, family)
        self.weights = dict(zip(PAIR_LOSSES, weights, strict=True))

    def object_losses(
        self, objects: ObjectGeometry, targets: list[dict[str, Tensor]]
    ) -> tuple[Tensor, Tensor]:
        """The geometry branch's (attach, rotation) losses, per object."""
        turns = pad_cat([t["tool_turns"][None] for t in targets], 1, 0.0)
        turns_valid = pad_cat(
            [torch.ones_like(t["tool_turns"][None, :, 0], dtype=torch.bool) for t in targets],
            1,
            False,
        )
        tool_q = torch.stack([t["tool_q"] for t in targets])
        obj_q = pad_cat([t["obj_q"] for t in targets], 1, 0.0)
        obj_valid = pad_cat([t["obj_valid"] for t in targets], 1, False)
        ratio = self.weights["attach"] / self.weights["quaternion"]
        if objects.part_poses is not None:
            tool_labels = quaternion_to_matrix(turns) @ quaternion_to_matrix(tool_q)[:, None]
            return table_losses(
                objects,
                quaternion_to_matrix(obj_q),
                pad_cat([t["obj_xyz"] for t in targets], 1, 0.0),
                obj_valid,
                tool_labels,
                turns_valid,
                ratio,
            )
        return object_losses(
            objects,
            pad_cat([t["obj_uv"] for t in targets], 1, 0.0),
            obj_q,
            obj_valid,
            tool_q,
            turns,
            turns_valid,
            ratio,
        )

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
        if out.objects is not None:
            losses["attach"], losses["quaternion"] = self.object_losses(out.objects, targets)
        elif bool(geometry.any()):
            turns = pad_cat([t["tool_turns"][None] for t in targets], 1, 0.0)[out.owner][geometry]
            turns_valid = pad_cat(
                [torch.ones_like(t["tool_turns"][None, :, 0], dtype=torch.bool) for t in targets],
                1,
                False,
            )[out.owner][geometry]
            losses["attach"], losses["quaternion"] = geometry_losses(
                out.attach_uv[geometry],
                out.attach_scale[geometry],
                out.quaternions[geometry],
                pad_cat([t["equiv_uv"] for t in targets], 2, 0.0)[geometry],
                pad_cat([t["equiv_q"] for t in targets], 2, 0.0)[geometry],
                pad_cat([t["equiv_valid"] for t in targets], 2, False)[geometry],
                turns,
                turns_valid,
                (self.weights["attach"], self.weights["quaternion"]),
            )
        else:  # keep every head in the graph so DDP sees the same parameters on every rank
            zero = (out.attach_uv.sum() + out.quaternions.sum()) * 0.0
            losses["attach"] = zero
            losses["quaternion"] = zero
        if out.part_families is not None and out.tool_families is not None:
            losses["family"] = family_loss(
                out.part_families, torch.cat([t["part_families"] for t in targets])
            ) + family_loss(out.tool_families, torch.stack([t["tool_family"] for t in targets]))
        return {k: v * self.weights[k] for k, v in losses.items()}
