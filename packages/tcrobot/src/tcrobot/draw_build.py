"""A picture of a simulated build: the tool the robot made beside the tool it was shown.

Both are drawn from above at one scale, as the shapes `tcrobot sim` scores: the reference
tool (white) moved so that its joint lies on the built tool's, and the two placed parts (green
and yellow) with the reference's outline over them, so a glance says which part is off and by
how much. The caption gives the IoU and the outcome.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import manifold3d as m3d
import numpy as np

from .draw import GREEN, RED, WHITE, YELLOW, save_png

PANEL = 320  # px: each panel's side
MARGIN = 0.1  # of the drawn extent, left free about the shapes
CAPTION = 28  # px: the caption's strip


def _outlines(solid: m3d.Manifold) -> list[np.ndarray]:
    """The solid's silhouette from above, as polygons in world (x, y) metres."""
    return [np.asarray(p, dtype=np.float64) for p in solid.project().to_polygons()]


def _to_pixels(polygons: list[np.ndarray], centre: np.ndarray, scale: float) -> list[np.ndarray]:
    """World (x, y) to panel pixels: x to the right, y up, `scale` px per metre."""
    out = []
    for p in polygons:
        u = (p[:, 0] - centre[0]) * scale + PANEL / 2
        v = PANEL / 2 - (p[:, 1] - centre[1]) * scale
        out.append(np.rint(np.stack([u, v], axis=1)).astype(np.int32))
    return out


def draw_build(
    parts: list[m3d.Manifold], reference: m3d.Manifold, iou: float, failure: str | None
) -> np.ndarray:
    """The picture as a BGR image: the reference on the left, the built tool on the right.
    `failure` is the outcome's reason (None: built); one other than the IoU is captioned."""
    shapes = [_outlines(reference)] + [_outlines(p) for p in parts]
    points = np.concatenate([p for polys in shapes for p in polys if len(p)])
    lo, hi = points.min(axis=0), points.max(axis=0)
    scale = PANEL * (1 - 2 * MARGIN) / max(float((hi - lo).max()), 1e-6)
    pixels = [_to_pixels(polys, (lo + hi) / 2, scale) for polys in shapes]
    left = np.zeros((PANEL, PANEL, 3), np.uint8)
    right = np.zeros_like(left)
    cv2.fillPoly(left, pixels[0], WHITE)
    for polys, colour in zip(pixels[1:], (GREEN, YELLOW), strict=True):
        cv2.fillPoly(right, polys, colour)
    cv2.polylines(right, pixels[0], True, WHITE, 1, cv2.LINE_AA)
    for panel, name in ((left, "reference"), (right, "built")):
        cv2.putText(panel, name, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, WHITE, 1, cv2.LINE_AA)
    picture = np.concatenate([left, np.full((PANEL, 4, 3), 80, np.uint8), right], axis=1)
    strip = np.zeros((CAPTION, picture.shape[1], 3), np.uint8)
    caption = f"IoU {iou:.2f}: " + ("built" if failure is None else "not built")
    if failure is not None and not failure.startswith("IoU"):
        caption += f" ({failure})"
    colour = GREEN if failure is None else RED
    cv2.putText(strip, caption, (8, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, colour, 1, cv2.LINE_AA)
    return np.concatenate([picture, strip], axis=0)


def write_build_picture(
    path: str | Path,
    parts: list[m3d.Manifold],
    reference: m3d.Manifold,
    iou: float,
    failure: str | None,
) -> None:
    save_png(path, draw_build(parts, reference, iou, failure))
