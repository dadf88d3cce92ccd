"""How well anchor sizes fit the labelled boxes: for each candidate set (one size per level, the
FPN's strides), the share of boxes whose best anchor reaches the RPN's IoU thresholds.

    .venv/bin/python bench/detection/anchor_fit.py --shards /work/runs/geo/train --limit 2000 \
        --input 256x192 --sizes 16,32,64 24,48,96 32,64,128
    .venv/bin/python bench/detection/anchor_fit.py ... --sizes 12.8,25.6,51.2,102.4 --stride 16

Sizes are in input pixels; the model's `anchor_sizes` are at 640 px width (input / 640 times).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from tcmodel.evaluate import iter_samples
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.image_list import ImageList
from torchvision.ops import box_iou

RATIOS = (0.25, 0.5, 1.0, 2.0, 4.0)


def boxes_at_input(shards: str, limit: int, size: tuple[int, int]) -> dict[str, torch.Tensor]:
    """The tool's and the parts' labelled boxes, scaled to the input size."""
    out: dict[str, list[list[float]]] = {"tool": [], "parts": []}
    for s in iter_samples(shards, limit):
        sx, sy = size[0] / s.camera.width, size[1] / s.camera.height
        for kind, boxes in (("tool", [s.tool.box]), ("parts", [p.box for p in s.parts])):
            out[kind] += [[b[0] * sx, b[1] * sy, b[2] * sx, b[3] * sy] for b in boxes]
    return {k: torch.tensor(v) for k, v in out.items()}


def describe(boxes: torch.Tensor) -> str:
    wh = (boxes[:, 2:] - boxes[:, :2]).clamp(min=1e-3)
    side = wh.prod(1).sqrt().numpy()
    aspect = (wh.max(1).values / wh.min(1).values).numpy()
    p = np.percentile(side, [5, 50, 95]).round(0)
    return (
        f"{len(boxes)} boxes, sqrt(area) p5/50/95 {p[0]:.0f}/{p[1]:.0f}/{p[2]:.0f} px, "
        f"aspect median {np.median(aspect):.1f} p90 {np.percentile(aspect, 90):.1f}"
    )


def best_iou(
    boxes: torch.Tensor, sizes: tuple[float, ...], size: tuple[int, int], stride: int
) -> np.ndarray:
    """Each box's best IoU with the anchors of levels at strides 4, 8, 16 ... (the FPN's), or
    of all sizes at one `stride` (the single-level model's)."""
    w, h = size
    if stride:
        gen = AnchorGenerator((sizes,), (RATIOS,))
        feats = [torch.zeros(1, 1, h // stride, w // stride)]
    else:
        gen = AnchorGenerator(tuple((s,) for s in sizes), (RATIOS,) * len(sizes))
        feats = [torch.zeros(1, 1, h // (4 * 2**k), w // (4 * 2**k)) for k in range(len(sizes))]
    anchors = gen(ImageList(torch.zeros(1, 1, h, w), [(h, w)]), feats)[0]
    return box_iou(boxes, anchors).max(1).values.numpy()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shards", required=True)
    p.add_argument("--limit", type=int, default=2000)
    p.add_argument("--input", default="256x192", help="the preset's input size, WxH")
    p.add_argument("--sizes", nargs="+", default=["16,32,64", "24,48,96", "32,64,128"])
    p.add_argument("--stride", type=int, default=0, help="all sizes on one level of this stride")
    a = p.parse_args()
    size = tuple(int(v) for v in a.input.split("x"))
    boxes = boxes_at_input(a.shards, a.limit, size)  # type: ignore[arg-type]
    for kind, b in boxes.items():
        print(f"{kind}: {describe(b)}")
    print("sizes (input px) | kind | best-anchor IoU median | >= 0.5 | >= 0.6 | >= 0.7")
    for spec in a.sizes:
        sizes = tuple(float(v) for v in spec.split(","))
        for kind, b in boxes.items():
            iou = best_iou(b, sizes, size, a.stride)  # type: ignore[arg-type]
            print(
                f"{spec} | {kind} | {np.median(iou):.2f} | {(iou >= 0.5).mean():.0%} | "
                f"{(iou >= 0.6).mean():.0%} | {(iou >= 0.7).mean():.0%}"
            )


if __name__ == "__main__":
    main()
