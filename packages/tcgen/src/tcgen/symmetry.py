"""Every proper rotation that maps a solid onto itself, found from its geometry.

A part whose roll cannot be seen, or that looks the same turned end for end, has several labels
that build the same tool; the depth image cannot tell them apart, so a loss or a metric that
knows only one of them chases a target up to 180 degrees away. This module lists them all.

"Maps onto itself" means a volumetric self-IoU of at least `min_iou` after the turn, measured
with exact manifold3d booleans. The candidates are the turns about the principal axes of the
solid's volume (through its centre of volume): 180-degree flips, 3- and 4-fold turns, and a
continuous axis of revolution; the turns the solid keeps are closed under composition.

Booleans of a solid with its own turned copy cost milliseconds (every face meets a face), so a
candidate meets cheaper tests first:

- moments (exact): a turn with self-IoU >= t moves at most 2 (1 - t) / (1 + t) of the volume,
  so it changes no second or third volume moment by more than that share of the volume times
  the largest value the moment's monomial takes on the solid (a bound read from the vertices);
- sampled points: a turn that holds keeps at least 2 t / (1 + t) of the volume in place; one
  seen keeping ten standard errors less on SAMPLE_POINTS points inside the solid is dropped;
- the mesh (exact): a turn that maps the mesh onto itself, vertex to vertex (to MESH_TOLERANCE
  of its size) and face to face (a flat face triangulated another way counts as the same face:
  same outline), holds with a self-IoU of 1; procedural tools are mostly such meshes.

Only what these do not decide takes a boolean, and every turn listed has passed one.
"""

from __future__ import annotations

from hashlib import blake2b
from itertools import product

import manifold3d as m3d
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .geometry import canonical_quat
from .sample import Symmetry
from .tools.base import to_arrays

DEFAULT_MIN_IOU = 0.95
# a solid that keeps these turns about an axis is round: 45 degrees undoes the 2-, 4- and 8-fold
# prisms, 30 the 3- and 6-fold, 105 the 5-fold; multiples of 15 degrees keep the 24-sided circles
# of procedural tools exact, so a round one needs no boolean
REVOLUTION_DEGREES = (45.0, 30.0, 105.0)
FOLDS = (2, 3, 4)
# a bound on the closure, so that it ends: turns that hold only to a low threshold
# (`--symmetry-iou 0.85`) can generate no finite group, and closing them would never end. It must
# not cut what ends by itself at the default threshold: a part round about one axis (but not
# round enough for the revolution test) makes D24, 47 turns, and a near-round ladle part's turns
# of 6 to 90 degrees and flips made 49 (the most on the reference runs' 2,500 samples)
MAX_GROUP = 64
SAME_TURN_DEGREES = 1.0
SAMPLE_POINTS = 512
POINTS_REJECT_MARGIN = 0.075  # ten standard errors of the sampled share at a kept share 0.974
MESH_TOLERANCE = 1e-5  # of the solid's size: vertices this close after a turn are the same
# Keast's 5-point rule: exact for cubic polynomials on a tetrahedron (barycentric, weight)
_KEAST = (
    ((0.25, 0.25, 0.25, 0.25), -0.8),
    ((0.5, 1 / 6, 1 / 6, 1 / 6), 0.45),
    ((1 / 6, 0.5, 1 / 6, 1 / 6), 0.45),
    ((1 / 6, 1 / 6, 0.5, 1 / 6), 0.45),
    ((1 / 6, 1 / 6, 1 / 6, 0.5), 0.45),
)


def find_symmetry(solid: m3d.Manifold, min_iou: float = DEFAULT_MIN_IOU) -> Symmetry:
    """The symmetries of a solid; the same mesh gives the same answer (cached by content)."""
    vertices, faces = to_arrays(solid)
    key = blake2b(vertices.tobytes() + faces.tobytes(), digest_size=16).digest()
    return _cached(key, solid, vertices, faces, min_iou)


_CACHE: dict[tuple[bytes, float], Symmetry] = {}
_CACHE_SIZE = 256


def _cached(key: bytes, solid, vertices, faces, min_iou: float) -> Symmetry:
    hit = _CACHE.get((key, min_iou))
    if hit is None:
        hit = _search(solid, vertices, faces, min_iou, key)
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[(key, min_iou)] = hit
    return {"center": list(hit["center"]), "axis": hit["axis"], "turns": list(hit["turns"])}


def covers(symmetry: Symmetry, rotation: np.ndarray, atol: float = 1e-3) -> bool:
    """Whether a rotation (3x3, about the symmetry's centre, in the object's frame) is one the
    symmetry lists: the identity or a turn, either composed with any turn about the axis."""
    axis = None if symmetry["axis"] is None else np.asarray(symmetry["axis"])
    for q in [[0.0, 0.0, 0.0, 1.0], *symmetry["turns"]]:
        D = Rotation.from_quat(q).as_matrix().T @ rotation
        if axis is not None and np.allclose(D @ axis, axis, atol=atol):
            return True
        if axis is None and np.allclose(D, np.eye(3), atol=atol):
            return True
    return False


def self_iou(solid: m3d.Manifold, rotation: np.ndarray, center: np.ndarray) -> float:
    """Volumetric IoU of a solid with itself turned by `rotation` (3x3) about `center`."""
    T = np.zeros((3, 4))
    T[:, :3] = rotation
    T[:, 3] = center - rotation @ center
    inter = (solid ^ solid.transform(T)).volume()
    volume = solid.volume()
    return float(inter / (2 * volume - inter))


def principal_frame(solid: m3d.Manifold) -> tuple[np.ndarray, np.ndarray]:
    """(centre of volume, principal axes as the columns of a 3x3): the frame the candidate
    turns are taken about."""
    center, axes, *_ = _moments(*to_arrays(solid))
    return center, axes


class _Checker:
    """Decides whether turns about the centre of volume keep the solid (filter, then boolean)."""

    def __init__(
        self, solid: m3d.Manifold, vertices: np.ndarray, faces: np.ndarray, min_iou, key: bytes
    ):
        self.solid = solid
        self.min_iou = min_iou
        self.center, self.axes, second, third, volume = _moments(vertices, faces)
        self.local = (vertices - self.center) @ self.axes  # principal coordinates
        self.second, self.third = second, third
        self.faces = faces
        self.face_set = {tuple(f) for f in np.sort(faces, axis=1).tolist()}
        self.tree = cKDTree(self.local)
        self.tolerance = MESH_TOLERANCE * float(np.ptp(self.local, axis=0).max())
        self.moved = 2.0 * (1.0 - min_iou) / (1.0 + min_iou) * volume  # most volume a turn moves
        self.kept = 2.0 * min_iou / (1.0 + min_iou)  # least share of the volume a turn keeps
        self.inside = _points_inside(solid, vertices, key) - self.center

    def holds(self, R: np.ndarray) -> bool:
        """R: rotation in principal coordinates."""
        if not self._moments_allow(R) or not self._points_allow(R):
            return False
        return self._maps_mesh(R) or self._iou(R) >= self.min_iou

    def _points_allow(self, R: np.ndarray) -> bool:
        """Whether enough of a fixed sample of points inside the solid stay inside once turned:
        a turn that holds keeps `kept` of the volume (0.974 at 0.95), which SAMPLE_POINTS points
        estimate with a standard error of 0.007; a turn seen keeping POINTS_REJECT_MARGIN less,
        ten standard errors short, is dropped without a boolean."""
        turned = self.inside @ self.to_object(R).T + self.center
        share = np.count_nonzero(self.solid.winding_number(turned)) / len(turned)
        return share >= self.kept - POINTS_REJECT_MARGIN

    def _maps_mesh(self, R: np.ndarray) -> bool:
        distance, index = self.tree.query(self.local @ R.T)
        if distance.max() > self.tolerance or len(np.unique(index)) != len(index):
            return False
        turned = {tuple(f) for f in np.sort(index[self.faces], axis=1).tolist()}
        # a flat region may be cut into triangles another way: the same outline is the same face
        return _outline(turned - self.face_set) == _outline(self.face_set - turned)

    def _moments_allow(self, R: np.ndarray) -> bool:
        bound = np.maximum(np.abs(self.local).max(0), np.abs(self.local @ R.T).max(0))
        second = R @ self.second @ R.T
        if np.any(np.abs(second - self.second) > self.moved * np.outer(bound, bound) + 1e-15):
            return False
        third = np.einsum("ia,jb,kc,abc->ijk", R, R, R, self.third)
        limit = self.moved * np.einsum("i,j,k->ijk", bound, bound, bound)
        return not np.any(np.abs(third - self.third) > limit + 1e-18)

    def _iou(self, R: np.ndarray) -> float:
        return self_iou(self.solid, self.to_object(R), self.center)

    def to_object(self, R: np.ndarray) -> np.ndarray:
        return self.axes @ R @ self.axes.T


def _search(solid, vertices, faces, min_iou: float, key: bytes) -> Symmetry:
    check = _Checker(solid, vertices, faces, min_iou, key)
    axis = next(
        (
            k
            for k in range(3)
            if all(check.holds(_turn(_unit(k), np.deg2rad(d))) for d in REVOLUTION_DEGREES)
        ),
        None,
    )
    if axis is not None:
        # with the axis one perpendicular flip stands for all, but a solid round only to the
        # threshold may keep one and not the other: either one listed is the family
        flips = (_turn(_unit((axis + j) % 3), np.pi) for j in (1, 2))
        kept = next(([flip] for flip in flips if check.holds(flip)), [])
        axis_vector = _signed(check.axes[:, axis])
    else:
        kept = _finite_group(check)
        axis_vector = None
    turns = sorted(
        (_floats(canonical_quat(Rotation.from_matrix(check.to_object(R)).as_quat())) for R in kept),
    )
    return {"center": _floats(check.center), "axis": axis_vector, "turns": turns}


def _finite_group(check: _Checker) -> list[np.ndarray]:
    """The turns about principal axes that hold, with in-plane flips where a fold leaves the
    plane's axes undecided, closed under composition (each product checked too)."""
    kept: list[np.ndarray] = []
    for k, n in product(range(3), FOLDS):
        R = _turn(_unit(k), 2 * np.pi / n)
        if check.holds(R):
            kept.append(R)
            if n > 2:
                kept += _in_plane_flips(check, k, n)
    return _closure(check, kept)


def _in_plane_flips(check: _Checker, k: int, n: int) -> list[np.ndarray]:
    """Flips across an n-fold axis, where the principal axes of the plane are arbitrary (its two
    moments are equal): a flip axis of a regular n-gon runs through a corner or halfway between
    two, so try the direction of the vertex farthest from the axis and 90/n degrees from it (the
    n-fold turn gives the rest)."""
    a, b = (k + 1) % 3, (k + 2) % 3
    far = check.local[np.argmax(np.hypot(check.local[:, a], check.local[:, b]))]
    corner = np.arctan2(far[b], far[a])
    found = []
    for phi in (corner, corner + np.pi / (2 * n)):
        R = _turn(np.cos(phi) * _unit(a) + np.sin(phi) * _unit(b), np.pi)
        if check.holds(R):
            found.append(R)
    return found


def _closure(check: _Checker, generators: list[np.ndarray]) -> list[np.ndarray]:
    """The generators' products that hold, closed under composition; stopped at MAX_GROUP
    turns, since each one kept holds but a threshold well below 1 (`--symmetry-iou 0.85`) can
    let through turns, about different axes, whose products never close."""
    group = [np.eye(3)]
    frontier = list(generators)
    while frontier and len(group) <= MAX_GROUP:
        R = frontier.pop(0)
        if any(_same(R, G) for G in group):
            continue
        if not any(_same(R, G) for G in generators) and not check.holds(R):
            continue
        group.append(R)
        frontier += [R @ G for G in group] + [G @ R for G in group]
    return group[1:]


def _points_inside(solid: m3d.Manifold, vertices: np.ndarray, key: bytes) -> np.ndarray:
    """SAMPLE_POINTS points drawn uniformly inside the solid (from its bounding box, kept by
    winding number), seeded by the mesh's content key so the same mesh gets the same ones."""
    rng = np.random.default_rng(int.from_bytes(key, "little"))
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    fill = solid.volume() / max(float(np.prod(hi - lo)), 1e-18)
    found: list[np.ndarray] = []
    count = 0
    while count < SAMPLE_POINTS:
        batch = rng.uniform(lo, hi, size=(int(1.3 * SAMPLE_POINTS / max(fill, 0.01)), 3))
        batch = batch[np.asarray(solid.winding_number(batch)) != 0]
        found.append(batch)
        count += len(batch)
    return np.concatenate(found)[:SAMPLE_POINTS]


def _outline(faces: set[tuple[int, int, int]]) -> set[tuple[int, int]]:
    """The edges that bound a set of triangles (those only one of them has)."""
    edges: dict[tuple[int, int], int] = {}
    for a, b, c in faces:
        for e in ((a, b), (b, c), (a, c)):
            edges[e] = edges.get(e, 0) + 1
    return {e for e, n in edges.items() if n == 1}


def _moments(vertices: np.ndarray, faces: np.ndarray):
    """Centre of volume, principal axes (columns), second and third central moments in them,
    and the volume: exact for a closed mesh (signed tetrahedra, Keast's cubic rule)."""
    tri = vertices[faces]
    origin = vertices.mean(axis=0)
    tets = np.concatenate([np.broadcast_to(origin, (len(tri), 1, 3)), tri], axis=1)
    edges = tets[:, 1:] - tets[:, :1]
    vol = np.einsum("ij,ij->i", edges[:, 0], np.cross(edges[:, 1], edges[:, 2])) / 6.0
    volume = vol.sum()
    center = (vol[:, None] * tets.mean(axis=1)).sum(axis=0) / volume
    points = np.stack([np.asarray(b) @ tets for b, _ in _KEAST], axis=1) - center  # (T, 5, 3)
    weights = np.array([w for _, w in _KEAST])[None, :] * vol[:, None]  # (T, 5)
    second = np.einsum("tp,tpi,tpj->ij", weights, points, points)
    _, axes = np.linalg.eigh(second)
    local = points @ axes
    second = np.einsum("tp,tpi,tpj->ij", weights, local, local)
    third = np.einsum("tp,tpi,tpj,tpk->ijk", weights, local, local, local)
    return center, axes, second, third, float(volume)


def _turn(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation about a unit axis (scipy's Rotation costs more than the check)."""
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return c * np.eye(3) + s * cross + (1.0 - c) * np.outer(axis, axis)


def _unit(k: int) -> np.ndarray:
    e = np.zeros(3)
    e[k] = 1.0
    return e


def _same(A: np.ndarray, B: np.ndarray) -> bool:
    cos = (np.trace(A.T @ B) - 1.0) / 2.0
    return bool(cos > np.cos(np.deg2rad(SAME_TURN_DEGREES)))


def _signed(v: np.ndarray) -> list[float]:
    """An axis direction with one spelling: its largest component positive."""
    return _floats(v if v[np.argmax(np.abs(v))] > 0 else -v)


def _floats(a) -> list[float]:
    return [float(x) for x in np.asarray(a).ravel()]


__all__ = [
    "DEFAULT_MIN_IOU",
    "Symmetry",
    "covers",
    "find_symmetry",
    "principal_frame",
    "self_iou",
]
