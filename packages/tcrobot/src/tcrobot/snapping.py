"""Quaternion snapping: the paper's fix for rotations a model predicts a few degrees off.

The paper keeps the two parts' minimum enclosing rectangles parallel or perpendicular to each
other and picks, of those configurations, the one nearest the predicted rotations. A part
often has to tilt as well (it lies on another face than it has in the tool: a quarter or half
turn about a horizontal axis), which no rectangle on the table can say anything about, so:

- the predicted tilt is kept as it is; only the turn about the table's normal (yaw) snaps;
- each part's rectangle side (long or short, whichever stays nearer horizontal once rotated)
  is taken through its predicted rotation, and the angle between the two parts' sides is
  snapped to the nearest multiple of 90 degrees;
- the correction is split evenly between the two parts, which is the least total turn away
  from the prediction, so the built tool keeps the predicted heading;
- a rectangle whose angle means nothing (a disc, `Rectangle.sharpness` near 1) snaps nothing.

Turning a rotation R about the table's normal by d gives Rz(d) R: its tilt is unchanged.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

MIN_SHARPNESS = 1.25  # a rectangle turned 15 degrees grows less than this: its angle is noise
TOLERANCE = np.deg2rad(5.0)  # farther from parallel or perpendicular: the parts are not so
QUARTER = np.pi / 2


def yaw(angle: float) -> np.ndarray:
    """3x3 turn about the table's normal (z)."""
    return Rotation.from_rotvec([0.0, 0.0, angle]).as_matrix()


def side_heading(rotation: np.ndarray, axis: np.ndarray) -> float:
    """Heading (about z) of a rectangle's side after the rotation, modulo 90 degrees.

    The side is the long one (`axis`) or the short one, whichever the rotation leaves nearer
    horizontal; modulo a quarter turn both say the same about parallel or perpendicular.
    """
    long_side = rotation @ np.array([axis[0], axis[1], 0.0])
    short_side = rotation @ np.array([-axis[1], axis[0], 0.0])
    side = long_side if abs(long_side[2]) <= abs(short_side[2]) else short_side
    return float(np.arctan2(side[1], side[0]) % QUARTER)


def snap_error(rotations: list[np.ndarray], axes: list[np.ndarray]) -> float:
    """How far the two rotated rectangles are from parallel or perpendicular, in (-45, 45] deg."""
    e = side_heading(rotations[0], axes[0]) - side_heading(rotations[1], axes[1])
    e = (e + QUARTER / 2) % QUARTER - QUARTER / 2
    return QUARTER / 2 if e <= -QUARTER / 2 + 1e-12 else float(e)


def snap(
    rotations: list[np.ndarray],
    axes: list[np.ndarray],
    sharpness: list[float],
    tolerance: float = TOLERANCE,
) -> tuple[list[np.ndarray], list[float]]:
    """Snapped rotations (table frame) and the yaw correction given to each, in radians."""
    e = snap_error(rotations, axes)
    if min(sharpness) < MIN_SHARPNESS or abs(e) > tolerance:
        return [r.copy() for r in rotations], [0.0, 0.0]
    corrections = [-e / 2, e / 2]
    return [yaw(d) @ r for d, r in zip(corrections, rotations, strict=True)], corrections
