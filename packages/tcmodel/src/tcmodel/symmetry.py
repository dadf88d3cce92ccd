"""Symmetric parts and tools: the labels that build the same tool, and errors that forgive them.

A label's `symmetry` (schema 2) is None (unknown) or, in the object's own frame (the frame whose
camera-frame pose is the label's `pose`), `{"center", "axis", "turns"}`: any rotation about
`axis` through `center`, and each of `turns` (quaternions about `center`), maps the object onto
itself. Everything below is in the camera frame; quaternions are (x, y, z, w).

- A part turn S (part k at pose (R_k, t_k), attach point p_k, label rotation q_k) gives the label
  p_k' = R_k (S (a_k - c) + c) + t_k, a_k = R_k^T (p_k - t_k), and q_k' = q_k R_k S^T R_k^T.
- A tool turn F, shared by both parts of a pair, gives q_k' = (R_tool F R_tool^T) q_k for both
  at once; the parts' attach points stay.

The losses enumerate the equivalents (an axis sampled every `LOSS_AXIS_STEPS`-th of a turn);
the metrics use a closed form for a part's axis (swing-twist: the least angle over the twists
about the camera-frame axis) and enumerate the finite turns, a tool's axis sampled finely.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

LOSS_AXIS_STEPS = 72  # 5 degrees: a label at most 2.5 degrees from the nearest sample
METRIC_AXIS_STEPS = 720  # a tool's axis in the metrics: within 0.25 degrees per part


class SymmetryError(ValueError):
    """A `symmetry` label that is not schema 2's {"center", "axis", "turns"}."""


@dataclass(frozen=True)
class Symmetry:
    """The rotations about `center` that map an object onto itself, in its own frame."""

    center: np.ndarray  # (3,)
    axis: np.ndarray | None  # (3,) unit, or None
    turns: np.ndarray  # (m, 4) quaternions, neither the identity nor about `axis`

    @classmethod
    def parse(cls, label: dict[str, Any] | None) -> Symmetry | None:
        """A label's `symmetry` dict; None stays None (unknown, as in schema 1 shards)."""
        if label is None:
            return None
        if not isinstance(label, dict) or not {"center", "axis", "turns"} <= set(label):
            raise SymmetryError(
                f"symmetry {label!r} is not a schema 2 {{'center', 'axis', 'turns'}} dict"
            )
        center = np.asarray(label["center"], dtype=np.float64)
        if center.shape != (3,):
            raise SymmetryError(f"symmetry center {label['center']!r} is not [x, y, z]")
        axis = None
        if label["axis"] is not None:
            axis = np.asarray(label["axis"], dtype=np.float64)
            if axis.shape != (3,) or np.linalg.norm(axis) < 1e-9:
                raise SymmetryError(f"symmetry axis {label['axis']!r} is not a non-zero [x, y, z]")
            axis = axis / np.linalg.norm(axis)
        turns = np.asarray(label["turns"], dtype=np.float64).reshape(-1, 4)
        if len(turns) and np.any(np.linalg.norm(turns, axis=1) < 1e-9):
            raise SymmetryError(f"symmetry turns {label['turns']!r} hold a zero quaternion")
        return cls(center, axis, turns)

    def finite(self) -> Rotation:
        """The identity, then the turns."""
        return Rotation.concatenate([Rotation.identity(), *map(Rotation.from_quat, self.turns)])

    def rotations(self, axis_steps: int) -> Rotation:
        """Every self-map S = Rot(axis, theta) T, T a finite one, theta on `axis_steps` steps of a
        turn (theta = 0 only without an axis); the identity first."""
        finite = self.finite()
        if self.axis is None:
            return finite
        theta = np.arange(axis_steps) * (2 * math.pi / axis_steps)
        twists = Rotation.from_rotvec(theta[:, None] * self.axis[None])
        return Rotation.concatenate([twists * t for t in finite])


def part_equivalents(
    quaternion: Sequence[float],
    point: Sequence[float],
    position: Sequence[float],
    orientation: Sequence[float],
    symmetry: Symmetry | None,
    axis_steps: int = LOSS_AXIS_STEPS,
) -> tuple[np.ndarray, np.ndarray]:
    """(E, 4) quaternions and (E, 3) attach points equivalent to one part's label (q, p) under
    its own turns; the label itself first, as given. Without a symmetry, E = 1."""
    q = np.asarray(quaternion, dtype=np.float64)
    p = np.asarray(point, dtype=np.float64)
    if symmetry is None:
        return q[None], p[None]
    r, t = Rotation.from_quat(orientation), np.asarray(position, dtype=np.float64)
    s = symmetry.rotations(axis_steps)
    a = r.inv().apply(p - t)
    points = r.apply(s.apply(a - symmetry.center) + symmetry.center) + t
    quats = (Rotation.from_quat(q) * r * s.inv() * r.inv()).as_quat()
    quats[0], points[0] = q, p  # exactly the label, not its round trip
    return quats, points


def tool_turns(
    orientation: Sequence[float], symmetry: Symmetry | None, axis_steps: int = LOSS_AXIS_STEPS
) -> np.ndarray:
    """(G, 4) camera-frame rotations R_tool F R_tool^T that left-multiply both parts' label
    quaternions of a pair under the tool's turns F; the identity first."""
    if symmetry is None:
        return np.array([[0.0, 0.0, 0.0, 1.0]])
    r = Rotation.from_quat(orientation)
    out = (r * symmetry.rotations(axis_steps) * r.inv()).as_quat()
    out[0] = [0.0, 0.0, 0.0, 1.0]
    return out


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) (x, y, z, w) quaternions, broadcast."""
    x1, y1, z1, w1 = np.moveaxis(a, -1, 0)
    x2, y2, z2, w2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        -1,
    )


def least_twist(d: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For unit quaternions d (..., 4) and a unit axis b (3,): (the least angle of d Rot(b, phi)
    over phi, in radians, and the phi that reaches it). With d = (v, w) the best |w'| is
    sqrt(w^2 + (v.b)^2): the swing left once the twist about b is taken out."""
    vb, w = d[..., :3] @ b, d[..., 3]
    cos_half = np.clip(np.sqrt(w * w + vb * vb), 0.0, 1.0)
    return 2.0 * np.arccos(cos_half), 2.0 * np.arctan2(-vb, w)


@dataclass
class PartLabel:
    """One part of a labelled pair, in the camera frame."""

    quaternion: np.ndarray  # (4,) the label's rotation
    point: np.ndarray  # (3,) the label's attach point
    position: np.ndarray  # (3,) the part's pose on the table
    orientation: np.ndarray  # (4,)
    symmetry: Symmetry | None


@dataclass
class PairMatch:
    """The equivalent label nearest a predicted pair: per part its rotation error (degrees) and
    the attach point (camera frame) and quaternion of that label."""

    rot_deg: np.ndarray  # (2,)
    points: np.ndarray  # (2, 3)
    quaternions: np.ndarray  # (2, 4)


def part_errors(
    pred: np.ndarray, label: PartLabel, turns: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each tool turn (G, 4), a camera-frame left factor of the label: (G,) the least angle
    (radians) between the prediction `pred` (4,) and the part's equivalent labels, and the
    finite turn (index into `Symmetry.finite()`) and axis twist (radians) that reach it."""
    q = np.asarray(label.quaternion, dtype=np.float64)
    conj = np.asarray(pred, dtype=np.float64) * [-1.0, -1.0, -1.0, 1.0]
    if label.symmetry is None:
        d = quat_mul(conj, quat_mul(turns, q))
        zeros = np.zeros(len(turns), dtype=np.int64)
        return 2.0 * np.arccos(np.clip(np.abs(d[:, 3]), 0.0, 1.0)), zeros, zeros * 0.0
    sym = label.symmetry
    r = Rotation.from_quat(label.orientation)
    under = (Rotation.from_quat(q) * r * sym.finite().inv() * r.inv()).as_quat()  # (M, 4)
    d = quat_mul(conj, quat_mul(turns[:, None], under[None]))  # (G, M, 4)
    if sym.axis is None:
        angles, theta = 2.0 * np.arccos(np.clip(np.abs(d[..., 3]), 0.0, 1.0)), np.zeros(d.shape[:2])
    else:  # q T' Rot(b, -theta) = q R (Rot(axis, theta) T)^T R^T: take the best twist
        angles, phi = least_twist(d, r.apply(sym.axis))
        theta = -phi
    k = np.argmin(angles, axis=1)
    rows = np.arange(len(turns))
    return angles[rows, k], k, theta[rows, k]


def label_at(
    label: PartLabel, turn: np.ndarray, k: int, theta: float
) -> tuple[np.ndarray, np.ndarray]:
    """(attach point, quaternion) of a part's equivalent label: under the tool turn `turn`, its
    finite turn k and its axis twist theta (as `part_errors` gives them)."""
    q = quat_mul(turn, np.asarray(label.quaternion, dtype=np.float64))
    sym = label.symmetry
    if sym is None or (k == 0 and theta == 0.0):
        return np.asarray(label.point, dtype=np.float64), q
    s = sym.finite()[k]
    if sym.axis is not None:
        s = Rotation.from_rotvec(theta * sym.axis) * s
    r, t = Rotation.from_quat(label.orientation), np.asarray(label.position, dtype=np.float64)
    a = r.inv().apply(np.asarray(label.point, dtype=np.float64) - t)
    point = r.apply(s.apply(a - sym.center) + sym.center) + t
    return point, (Rotation.from_quat(q) * r * s.inv() * r.inv()).as_quat()


def match_part(pred: np.ndarray, label: PartLabel) -> tuple[float, np.ndarray, np.ndarray]:
    """(least angle in radians, its attach point, its quaternion) of one part alone."""
    identity = np.array([[0.0, 0.0, 0.0, 1.0]])
    angles, k, theta = part_errors(pred, label, identity)
    return float(angles[0]), *label_at(label, identity[0], int(k[0]), float(theta[0]))


def match_pair(
    pred: np.ndarray,
    labels: Sequence[PartLabel],
    tool_orientation: Sequence[float],
    tool_symmetry: Symmetry | None,
    axis_steps: int = METRIC_AXIS_STEPS,
) -> PairMatch:
    """The equivalent label of a pair nearest the predicted quaternions `pred` (2, 4): the tool
    turn chosen jointly for both parts (least summed angle), each part's own turn for itself."""
    pred = np.asarray(pred, dtype=np.float64)
    pred = pred / np.linalg.norm(pred, axis=1, keepdims=True)
    turns = tool_turns(tool_orientation, tool_symmetry, axis_steps)
    errors = [part_errors(pred[m], labels[m], turns) for m in range(2)]
    g = int(np.argmin(errors[0][0] + errors[1][0]))
    chosen = [
        label_at(labels[m], turns[g], int(errors[m][1][g]), float(errors[m][2][g]))
        for m in range(2)
    ]
    return PairMatch(
        rot_deg=np.degrees([errors[m][0][g] for m in range(2)]),
        points=np.stack([c[0] for c in chosen]),
        quaternions=np.stack([c[1] for c in chosen]),
    )


def label_equivalents(
    sample: Any, pair: Any, axis_steps: int = LOSS_AXIS_STEPS
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """For each part of a labelled pair (in the order of `pair.parts`): (E, 2) attach points in
    the sample's pixels, (E, 4) quaternions and (E, 3) camera-frame attach points equivalent to
    its label, the label first.

    The pixels are the label's `attach_uv` moved by the projection of each equivalent point, so
    the label itself stays exactly as given.
    """
    parts = {p.index: p for p in sample.parts}
    out = []
    for m, index in enumerate(pair.parts):
        part = parts[index]
        quats, points = part_equivalents(
            pair.quaternions[m],
            pair.attach_xyz[m],
            part.pose.position,
            part.pose.orientation,
            Symmetry.parse(part.symmetry),
            axis_steps,
        )
        uv = np.asarray(pair.attach_uv[m], dtype=np.float64)
        projected = sample.camera.project(points)
        out.append((uv + projected - projected[0], quats, points))
    return out
