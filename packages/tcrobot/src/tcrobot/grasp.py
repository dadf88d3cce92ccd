"""Minimum enclosing rectangles on the table plane, and top-down parallel-jaw grasps from them.

As in the paper's Section V-B: the grasp sits at the rectangle's centre and closes across the
long edge (the fingers land on either long side). A part wider there than the gripper opens is
grasped at the cross-section nearest the centre that fits (a hammer head's stub of handle).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

TRIM = 0.005  # quantile of points left out at each side of a rectangle: sensor outliers
TRIM_ROUNDS = 2  # the trimmed rectangle's angle is better, and so is trimming along it
TILT_PROBE = np.deg2rad(15.0)  # rectangle turned this much to see whether its angle means much
STRIP_STEP = 0.005  # m between the cross-sections tried when the centre is too wide
MIN_STRIP_POINTS = 3
MIN_HOLD_HEIGHT = 0.008  # m: a cross-section thinner than this gives the pads little to hold


@dataclass(frozen=True)
class Gripper:
    """A parallel-jaw gripper, as the planner and the simulation model it."""

    opening: float = 0.08  # m: the widest the pads open
    finger_width: float = 0.02  # m: pad size along the closing line's normal
    finger_thickness: float = 0.01  # m
    finger_length: float = 0.05  # m: from the fingertip up to the palm
    clearance: float = 0.005  # m on each side: how much wider than the part the pads open


@dataclass
class Rectangle:
    """A rectangle on the table plane (table frame, metres), with OpenCV's angle normalised.

    `angle` is the long side's direction from the table's x axis in (-pi/2, pi/2], whatever
    convention the installed OpenCV's `minAreaRect` uses. `sharpness` is how much larger the
    part's bounding rectangle gets when turned by 15 degrees: near 1 for a disc, whose
    rectangle angle means nothing.
    """

    centre: np.ndarray  # (2,)
    length: float
    width: float
    angle: float
    sharpness: float

    @property
    def axis(self) -> np.ndarray:
        """Unit vector along the long side."""
        return np.array([np.cos(self.angle), np.sin(self.angle)])

    @property
    def normal(self) -> np.ndarray:
        """Unit vector along the short side (the long side turned +90 degrees)."""
        return np.array([-np.sin(self.angle), np.cos(self.angle)])

    def corners(self) -> np.ndarray:
        """(4, 2) corners, counter-clockwise."""
        a, n = self.axis * self.length / 2, self.normal * self.width / 2
        return self.centre + np.array([-a - n, a - n, a + n, -a + n])


def _wrap_half_turn(angle: float) -> float:
    """The same line direction as `angle`, in (-pi/2, pi/2]."""
    angle = (angle + np.pi / 2) % np.pi - np.pi / 2
    return np.pi / 2 if angle <= -np.pi / 2 + 1e-12 else angle


def _box_area(hull: np.ndarray, angle: float) -> float:
    """Area of the rectangle around the hull whose sides run along `angle` and across it."""
    c, s = np.cos(angle), np.sin(angle)
    rotated = hull @ np.array([[c, -s], [s, c]])
    extent = rotated.max(axis=0) - rotated.min(axis=0)
    return float(extent[0] * extent[1])


def _normalised(local: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """(centre, length, width, angle) of the minimum-area rectangle of float32 points.

    The angle is read from the corners `cv2.boxPoints` gives, not from the angle OpenCV
    reports, whose range and reference edge changed between OpenCV versions.
    """
    corners = cv2.boxPoints(cv2.minAreaRect(local)).astype(np.float64)
    e0, e1 = corners[1] - corners[0], corners[2] - corners[1]
    long_edge = e0 if np.linalg.norm(e0) >= np.linalg.norm(e1) else e1
    angle = _wrap_half_turn(float(np.arctan2(long_edge[1], long_edge[0])))
    sides = sorted((float(np.linalg.norm(e0)), float(np.linalg.norm(e1))))
    return corners.mean(axis=0), sides[1], sides[0], angle


def min_area_rect(xy: np.ndarray, pad: float = 0.0, trim: float = TRIM) -> Rectangle:
    """The minimum-area rectangle around points (N, 2), each side grown by `pad`.

    A depth sensor's error along the camera ray moves a point sideways on the table, most at
    the part's steep sides, and the rectangle of all points is as wide as its worst outliers:
    so the rectangle is fitted again to the points within the `trim` and 1 - `trim`
    quantiles along both sides of the rectangle before. `pad` is one pixel's footprint:
    rectangles through pixel centres are a pixel short of the object.
    """
    xy = np.asarray(xy, dtype=np.float64)
    origin = xy.mean(axis=0)
    local = ((xy - origin) * 1000.0).astype(np.float32)  # mm: float32 keeps sub-micron detail
    centre, length, width, angle = _normalised(local)
    if trim > 0 and len(local) > 1 / trim:
        kept = local
        for _ in range(TRIM_ROUNDS):
            c, s = np.cos(angle), np.sin(angle)
            uv = local @ np.array([[c, -s], [s, c]], dtype=np.float32)
            lo, hi = np.quantile(uv, [trim, 1 - trim], axis=0)
            kept = local[np.all((uv >= lo) & (uv <= hi), axis=1)]
            centre, length, width, angle = _normalised(kept)
        local = kept
    hull = cv2.convexHull(local).reshape(-1, 2).astype(np.float64)
    base = max(_box_area(hull, angle), 1e-12)
    sharpness = min(_box_area(hull, angle + d) for d in (TILT_PROBE, -TILT_PROBE)) / base
    return Rectangle(
        centre=centre / 1000.0 + origin,
        length=length / 1000.0 + pad,
        width=width / 1000.0 + pad,
        angle=angle,
        sharpness=sharpness,
    )


@dataclass
class Grasp:
    """A top-down grasp in the table frame: where the fingertips meet, and how wide to open.

    The gripper frame: z along the approach (down into the table), y along the closing line,
    x = y cross z along the rectangle's long side; its origin is midway between the fingertips.
    """

    centre: np.ndarray  # (3,) table frame
    angle: float  # the gripper's x axis (the rectangle's long side) from the table's x
    width: float  # m: opening, the part's width there plus the clearance on both sides
    part_width: float  # m: the part's extent between the fingers
    offset: float  # m along the long side from the rectangle's centre: 0 is the paper's grasp
    feasible: bool  # the opening fits the gripper

    def pose(self) -> np.ndarray:
        """Table-from-gripper 4x4."""
        c, s = np.cos(self.angle), np.sin(self.angle)
        T = np.eye(4)
        T[:3, :3] = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
        T[:3, 3] = self.centre
        return T


def plan_grasp(
    rect: Rectangle, xy: np.ndarray, height: np.ndarray, pad: float, gripper: Gripper
) -> Grasp:
    """The grasp across the long side at the centre, or at the nearest cross-section that fits.

    For each cross-section (a strip as wide as a finger pad) the part's extent along the
    closing line is measured from its points; the fingertips go to half the part's height
    there, so the pads hold it by its sides. A cross-section that fits but is thinner than
    MIN_HOLD_HEIGHT (a blade lying flat) is taken only if no thicker one fits. `pad` is one
    pixel's footprint: the part's width is uncertain by that much on each side.
    """
    rel = np.asarray(xy, dtype=np.float64) - rect.centre
    along, across = rel @ rect.axis, rel @ rect.normal
    reach = max(rect.length / 2 - gripper.finger_width / 2, 0.0)
    steps = np.arange(STRIP_STEP, reach + 1e-9, STRIP_STEP)
    candidates = []
    for offset in [0.0, *(s for step in steps for s in (step, -step))]:
        strip = np.abs(along - offset) <= gripper.finger_width / 2
        if strip.sum() < MIN_STRIP_POINTS:
            continue
        lo, hi = across[strip].min(), across[strip].max()
        part_width = float(hi - lo + pad)
        width = part_width + 2 * (gripper.clearance + pad)
        top = float(np.median(height[strip]))
        centre = rect.centre + offset * rect.axis + 0.5 * (lo + hi) * rect.normal
        grasp = Grasp(
            np.array([*centre, 0.5 * top]),
            rect.angle,
            width,
            part_width,
            offset,
            width <= gripper.opening,
        )
        if grasp.feasible and top >= MIN_HOLD_HEIGHT:
            return grasp
        candidates.append(grasp)
    fitting = [g for g in candidates if g.feasible]
    if fitting or candidates:
        return (fitting or candidates)[0]
    # too few points for any strip: the rectangle as a whole
    width = rect.width + 2 * (gripper.clearance + pad)
    centre = np.array([*rect.centre, 0.5 * float(np.median(height))])
    return Grasp(centre, rect.angle, width, rect.width, 0.0, width <= gripper.opening)
