"""Where a fitted pair term still chooses wrong, and how sure it is: on the labels' boxes.

Reads the caches of `pair_probe.py cache` (val sets, made with the pairs' fitness), the logits
a fit wrote (`pair_probe.py fit --scores F.npz`) and the shards the caches came from, and
prints

- the wrong top picks: how many keep one target part, what the part taken in the other's place
  is (its `source` in the labels, and whether it is of the reference tool's family), and the
  labels' fitness of the pair chosen (0: no construction at all);
- whether the sizes composed in the tool's frame tell the target from the wrong pick: each
  object's length, width and height (the size term's first three numbers) set onto its own
  axes by the branch's probabilities of each axis up, then the two parts' x extents summed and
  their y and z extents' maximum, against the tool's;
- whether the silhouettes from above tell them apart: each part's piece of its second-look map
  (higher than 5 mm) brought to the tool map's cells, in each of its 8 poses (quarter turns,
  mirrored), set at either end of the tool's piece where it covers most of the tool and least
  of the table, and the pair's two set at opposite ends: the IoU of their union with the tool;
- the confidence: of the samples whose top pair's softmax is above 0.9, the share that is
  right, and the temperature that fits the logits best (the least negative log-likelihood of
  the target): above 1 the scores are too sure, and sharpening them to raise ATS-T would only
  make them surer of the wrong picks too.

    .venv/bin/python bench/pairs/wrong_picks.py --val VAL3.npz,VAL2.npz \\
        --shards /work/runs/val3,/work/runs/val2 --limits 1600,400 --scores F.npz
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np
import torch
from pair_probe import Set, top_pairs
from scipy import ndimage
from tcgen.shards import ShardReader
from tcmodel.config import ModelConfig
from tcmodel.model.pairs import segment_log_softmax
from tcmodel.model.sizes import MIN_HEIGHT, centre_piece
from tcrobot.trials import tasks_of

TEMPERATURES = np.exp(np.linspace(np.log(0.25), np.log(4.0), 81))
SHIFTS = (-2, -1, 0, 1, 2)  # tool cells across the tool's axis, where a part is set


def samples_of(shards: str, limits: str) -> list:
    """The samples behind a comma-separated list of caches, in the caches' order."""
    out, readers = [], {}
    for path, limit in zip(shards.split(","), limits.split(","), strict=True):
        for shard, k in tasks_of(path, int(limit)):
            out.append(readers.setdefault(shard, ShardReader(shard))[k])
    return out


def in_tool_frame(sizes: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(N, 7) sizes, (N, 6) probabilities of +x, -x, +y, -y, +z, -z up -> (N, 3) expected
    extents along the object's own x, y, z: `poses.REST` lays x along the heading unless x is
    up (then y), so the length, width and height go to (x, y, z) with z up, (x, z, y) with y
    up and (y, z, x) with x up."""
    length, width, height = sizes[:, 0], sizes[:, 1], sizes[:, 2]
    up = faces.view(-1, 3, 2).sum(2)
    px, py, pz = up.unbind(1)
    x = pz * length + py * length + px * height
    y = pz * width + py * height + px * length
    z = pz * height + py * width + px * width
    return torch.stack([x, y, z], 1)


def composition_error(d: Set) -> torch.Tensor:
    """(P, 3) per pair: |a_x + b_x - t_x| / t_x, |max(a_y, b_y) - t_y| / t_y, the same in z."""
    parts = in_tool_frame(d.tensors["part_size"], d.tensors["part_face"])
    tool = in_tool_frame(d.tensors["tool_size"], d.tensors["tool_face"])
    a, b, t = parts[d.rows[:, 0]], parts[d.rows[:, 1]], tool[d.owner].clamp(min=1e-3)
    built = torch.stack([a[:, 0] + b[:, 0], a[:, 1].maximum(b[:, 1]), a[:, 2].maximum(b[:, 2])], 1)
    return (built - t).abs() / t


def pieces(maps: torch.Tensor) -> np.ndarray:
    """(N, c, c) cached height maps (in the model's depth units) -> each object's own piece."""
    return centre_piece(maps * ModelConfig().depth_scale > MIN_HEIGHT).numpy()


def poses_of(piece: np.ndarray, zoom: float) -> list[np.ndarray]:
    """A part's piece at the tool's cells in its 8 poses, each cut to its box."""
    small = ndimage.zoom(piece.astype(np.uint8), zoom, order=0).astype(bool)
    out = []
    for mirrored in (small, small[::-1]):
        for k in range(4):
            turned = np.rot90(mirrored, k)
            ys, xs = np.nonzero(turned)
            if len(ys):
                out.append(turned[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1])
    return out


def set_at_ends(poses: list[np.ndarray], tool: np.ndarray) -> list[np.ndarray | None]:
    """The part set at the tool's low-x and high-x ends: of its poses and shifts across, the
    one covering the most of the tool less what it lays on the table."""
    ys, xs = np.nonzero(tool)
    middle = (ys.min() + ys.max()) / 2
    best: list[np.ndarray | None] = [None, None]
    score = [-np.inf, -np.inf]
    c = tool.shape[0]
    for p in poses:
        h, w = p.shape
        for end, left in enumerate((xs.min(), xs.max() - w + 1)):
            for dy in SHIFTS:
                top = round(float(middle - (h - 1) / 2)) + dy
                ya, yb, xa, xb = max(top, 0), min(top + h, c), max(left, 0), min(left + w, c)
                if ya >= yb or xa >= xb:
                    continue
                placed = np.zeros_like(tool)
                placed[ya:yb, xa:xb] = p[ya - top : yb - top, xa - left : xb - left]
                fit = int((placed & tool).sum()) - int((placed & ~tool).sum())
                if fit > score[end]:
                    score[end], best[end] = fit, placed
    return best


def silhouette_iou(d: Set) -> torch.Tensor:
    """(P,) per pair: the IoU with the tool's piece of the two parts set at opposite ends."""
    cfg = ModelConfig()
    zoom = cfg.table_part / cfg.table_tool  # the same cells per side, sides of other lengths
    parts, tools = pieces(d.tensors["part_map"]), pieces(d.tensors["tool_map"])
    ends = [
        set_at_ends(poses_of(parts[k], zoom), tools[s]) for k, s in enumerate(d.part_of.tolist())
    ]
    out = []
    for (i, j), s in zip(d.rows.tolist(), d.owner.tolist(), strict=True):
        best, tool = 0.0, tools[s]
        for a, b in ((ends[i][0], ends[j][1]), (ends[i][1], ends[j][0])):
            if tool.any() and a is not None and b is not None:
                union = a | b
                best = max(best, (union & tool).sum() / (union | tool).sum())
        out.append(best)
    return torch.tensor(out, dtype=torch.float32)


def rule(name: str, d: Set, score: torch.Tensor, wrong: torch.Tensor, picks: tuple) -> None:
    """How often `score` ranks the target above the wrong pick, and chooses by itself."""
    top_of, target_of = picks
    n = len(d.counts)
    better = (score[target_of[wrong]] > score[top_of[wrong]]).float().mean()
    alone = float((top_pairs(score, d.owner, n) & d.right).sum()) / n
    print(f"{name}: the target above the wrong pick in {better:.1%}, alone chooses {alone:.1%}")


def nll(logits: torch.Tensor, d: Set, temperature: float) -> float:
    return float(-segment_log_softmax(logits / temperature, d.owner)[d.right].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--val", required=True, help="caches, comma-separated, with fitness")
    ap.add_argument("--shards", required=True, help="the caches' shards, comma-separated")
    ap.add_argument("--limits", required=True, help="the caches' --limit, comma-separated")
    ap.add_argument("--scores", required=True, help="a fit's logits (its val ones are read)")
    a = ap.parse_args()
    d = Set(a.val)
    logits = torch.as_tensor(np.load(a.scores)["val"]).float()
    samples = samples_of(a.shards, a.limits)
    n = len(d.counts)
    if len(samples) != n:
        raise SystemExit(f"{len(samples)} samples in --shards, {n} in --val")
    top = top_pairs(logits, d.owner, n)
    top_of = torch.zeros(n, dtype=torch.long).scatter(0, d.owner[top], torch.nonzero(top)[:, 0])
    target_of = torch.zeros(n, dtype=torch.long).scatter(
        0, d.owner[d.right], torch.nonzero(d.right)[:, 0]
    )
    wrong = [i for i in range(n) if not bool(d.right[top_of[i]])]
    kept, taken, zero = Counter(), Counter(), 0
    for i in wrong:
        s, j = samples[i], int(top_of[i])
        chosen = [s.parts[int(r - d.first[i])] for r in d.rows[j]]
        target = set(s.target.parts)
        kept[sum(p.index in target for p in chosen)] += 1
        for p in chosen:
            if p.index not in target:
                family = "its family" if p.family == s.tool.family else "another family"
                if p.family.startswith("primitive"):
                    family = "a primitive T, L, X or I part"
                taken[f"{p.source}, {family}"] += 1
        zero += float(d.fitness[j]) == 0.0
    print(f"{len(wrong)} of {n} top picks wrong; target parts kept: {dict(kept)}")
    print(f"the labels' fitness of the pair chosen is 0 in {zero} ({zero / len(wrong):.0%})")
    print("the part in the target part's place:", dict(taken.most_common()))
    idx, picks = torch.tensor(wrong), (top_of, target_of)
    composed = composition_error(d)
    rule("sizes composed in the tool's frame", d, -composed.sum(1), idx, picks)
    print(f"the target's x extents miss the tool's by {composed[d.right, 0].median():.1%} (median)")
    rule("silhouettes set at the tool's ends", d, silhouette_iou(d), idx, picks)
    p_top = segment_log_softmax(logits, d.owner).exp()[top]
    sure = p_top > 0.9
    right_top = d.right[top]
    print(
        f"top pair's softmax > 0.9 in {float(sure.float().mean()):.1%}, of which right "
        f"{float(right_top[sure].float().mean()):.1%}"
    )
    fitted = min(TEMPERATURES, key=lambda t: nll(logits, d, float(t)))
    print(
        f"temperature of least NLL {fitted:.2f} (NLL {nll(logits, d, float(fitted)):.3f} "
        f"against {nll(logits, d, 1.0):.3f} at 1); ATS-T(0.9) there "
        f"{d.ats(logits / float(fitted), 0.9):.1%} against {d.ats(logits, 0.9):.1%}"
    )


if __name__ == "__main__":
    main()
