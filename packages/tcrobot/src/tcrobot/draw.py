"""A picture of a plan in the style of the paper's Fig. 4.

Left: the parts depth, coloured by height, chosen parts boxed in green and the rest in red,
their rectangles, grasp lines (where the finger pads close) and attach points in red, and the
score in green. Right: a top-down view at one scale of the expected built tool's outline
(green) beside the reference tool's outline from the tool depth (white), so a glance says
whether the plan builds the right shape.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from tcgen import Camera
from tcgen.preview import colourise

from .plan import Plan, table_to_world

GREEN = (60, 200, 60)
RED = (60, 60, 230)
WHITE = (255, 255, 255)
YELLOW = (0, 220, 255)
TOP = 0.08  # m: heights coloured up to this
MIN_WIDTH = 640  # px: smaller depth images are drawn magnified, so lines and text stay legible


def _project(camera: Camera, world: np.ndarray, scale: int) -> np.ndarray:
    """Pixels of (N, 3) world points in the picture, `scale` times the depth image's size."""
    return (camera.project(camera.to_camera(world)) + 0.5) * scale - 0.5


def _int(points: np.ndarray) -> np.ndarray:
    return np.rint(points).astype(np.int32)


def _scene_panel(plan: Plan, parts_depth_mm: np.ndarray, camera: Camera, boxes: np.ndarray):
    scale = max(1, MIN_WIDTH // camera.width)
    img = colourise(parts_depth_mm, camera, TOP)
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    chosen = {p.index for p in plan.parts}
    for k, box in enumerate(boxes):
        colour = GREEN if k in chosen else RED
        x1, y1, x2, y2 = (int(v) for v in _int(np.asarray(box) * scale))
        cv2.rectangle(img, (x1, y1), (x2 - 1, y2 - 1), colour, 1 + (k in chosen))
    for p in plan.parts:
        corners = table_to_world(plan.world_from_table, p.rectangle.corners())
        cv2.polylines(img, [_int(_project(camera, corners, scale))], True, YELLOW, 1, cv2.LINE_AA)
        half = p.grasp.width / 2
        line = np.array([[0.0, -half, 0.0, 1.0], [0.0, half, 0.0, 1.0]]) @ p.pick.T
        a, b = _int(_project(camera, line[:, :3], scale))
        cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), WHITE, 2, cv2.LINE_AA)
        uv = _int(_project(camera, p.attach[None], scale))[0]
        cv2.circle(img, (int(uv[0]), int(uv[1])), 4, RED, -1, cv2.LINE_AA)
    x1, y1 = (int(v) for v in np.asarray(boxes[plan.parts[0].index][:2]) * scale)
    cv2.putText(
        img,
        f"Score: {plan.score:.2f}",
        (x1, max(y1 - 6, 14)),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        GREEN,
        1,
        cv2.LINE_AA,
    )
    return img


def _outline_panel(plan: Plan, size: int) -> np.ndarray:
    """Built (left, green) and reference (right, white) outlines, centred, one scale."""
    img = np.zeros((size, size, 3), np.uint8)
    shapes = [(plan.built_footprint, GREEN, "plan")]
    if plan.reference_footprint is not None:
        shapes.append((plan.reference_footprint, WHITE, "reference"))
    extent = max(float(np.ptp(s, axis=0).max()) for s, _, _ in shapes)
    scale = 0.8 * (size / len(shapes)) / max(extent, 1e-3)  # pixels per metre
    for k, (poly, colour, name) in enumerate(shapes):
        centre = np.array([(k + 0.5) * size / len(shapes), size / 2])
        # world x to the right, world y up
        middle = (poly.min(axis=0) + poly.max(axis=0)) / 2
        rel = (poly - middle) * scale * np.array([1.0, -1.0]) + centre
        cv2.polylines(img, [_int(rel)], True, colour, 1, cv2.LINE_AA)
        cv2.putText(
            img,
            name,
            (int(centre[0]) - 25, size - 8),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            colour,
            1,
            cv2.LINE_AA,
        )
    bar = 0.1 * scale  # a 10 cm scale bar
    cv2.line(img, (8, 12), (8 + int(bar), 12), WHITE, 1)
    cv2.putText(img, "10 cm", (8, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.35, WHITE, 1, cv2.LINE_AA)
    return img


def draw_plan(
    plan: Plan, parts_depth_mm: np.ndarray, camera: Camera, boxes: np.ndarray
) -> np.ndarray:
    """The picture as a BGR image."""
    left = _scene_panel(plan, parts_depth_mm, camera, boxes)
    right = _outline_panel(plan, left.shape[0])
    return np.concatenate([left, right], axis=1)


def write_picture(
    path: str | Path, plan: Plan, parts_depth_mm: np.ndarray, camera: Camera, boxes: np.ndarray
) -> None:
    save_png(path, draw_plan(plan, parts_depth_mm, camera, boxes))


def save_png(path: str | Path, image: np.ndarray) -> None:
    """Write a BGR picture, making its folder; an OSError names a path cv2 could not write."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: could not write the picture")
