"""From a reference tool to a table of candidate parts with fitness for every pair.

The rules are DESIGN.md's "Construction and labels". Each candidate part lives in its own
frame: for a part that fills a role in a construction of the reference tool, the origin is its
attach point (the centroid of its cut face) and its axes are the reference tool's, so "the part
placed in its role" is just the part translated to the construction's joint point. Distractors
that fill no role have their origin at their centre of mass.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations

import manifold3d as m3d
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .tools import Tool
from .tools.base import hull, to_arrays

MAX_CUT_ANGLE = np.deg2rad(45.0)
CUT_FRACTION = (0.25, 0.75)  # where along the main axis the plane crosses it
SQUARE_CUT_PROBABILITY = 0.25  # a saw cut square to the axis is common and keeps symmetry
SCALE_RANGE = (0.8, 1.2)
RESCALED_RANGES = ((0.5, 0.7), (1.35, 1.6))  # clearly out of the cut parts' range
MIN_PART_VOLUME_FRACTION = 0.03  # a ladle's handle is a few per cent of its volume
PLANE_TOLERANCE = 1e-7  # metres; cap vertices lie on the cut plane to this


@dataclass
class Cut:
    """A plane cut of a tool into two capped parts meeting at `joint` (tool frame)."""

    normal: np.ndarray
    offset: float
    fraction: float
    joint: np.ndarray
    halves: tuple[m3d.Manifold, m3d.Manifold]  # role 0 (behind the plane), role 1 (in front)
    pieces: tuple[list[np.ndarray], list[np.ndarray]]


@dataclass
class Candidate:
    """A part on the table, in its own frame (see the module docstring)."""

    family: str
    source: str
    solid: m3d.Manifold
    pieces: list[np.ndarray]
    roles: list[tuple[int, int]] = field(default_factory=list)  # (construction, role)


@dataclass
class Table:
    """The reference tool, the candidates in table order and the fitness of every pair."""

    tool: Tool
    joints: list[np.ndarray]  # per construction, in the tool frame
    candidates: list[Candidate]
    fitness: dict[tuple[int, int], float]
    target: tuple[int, int]

    def construction_of(self, i: int, j: int) -> int | None:
        """The construction whose two roles parts i and j fill, if any."""
        return _shared_construction(self.candidates[i], self.candidates[j])


# --- cutting ---------------------------------------------------------------------------------


def random_cut_normal(rng: np.random.Generator) -> np.ndarray:
    """A unit normal within 45 degrees of +x, uniform over that spherical cap."""
    if rng.random() < SQUARE_CUT_PROBABILITY:
        return np.array([1.0, 0.0, 0.0])
    cos_angle = rng.uniform(np.cos(MAX_CUT_ANGLE), 1.0)
    sin_angle = np.sqrt(1.0 - cos_angle**2)
    azimuth = rng.uniform(0.0, 2 * np.pi)
    return np.array([cos_angle, sin_angle * np.cos(azimuth), sin_angle * np.sin(azimuth)])


def cut_tool(tool: Tool, normal: np.ndarray, fraction: float) -> Cut | None:
    """Cut by the plane with this normal through the main axis at `fraction` of the length.

    Returns None when the cut is unusable: a part too small, or a cut face that is not one
    connected region containing its own centroid (there is no single point to attach at).
    """
    lo, hi = tool.bounds
    point = np.array([lo[0] + fraction * (hi[0] - lo[0]), 0.0, 0.0])
    offset = float(normal @ point)
    front, back = tool.solid.split_by_plane(tuple(normal), offset)
    total = tool.volume
    if min(front.volume(), back.volume()) < MIN_PART_VOLUME_FRACTION * total:
        return None
    joint = cap_centroid(back, normal, offset)
    if joint is None:
        return None
    pieces_back = clip_pieces(tool.pieces, -normal, -offset)
    pieces_front = clip_pieces(tool.pieces, normal, offset)
    return Cut(normal, offset, fraction, joint, (back, front), (pieces_back, pieces_front))


def clip_pieces(pieces: list[np.ndarray], normal: np.ndarray, offset: float) -> list[np.ndarray]:
    """The parts of convex pieces on the side `normal . x >= offset`; still convex, so exact."""
    out = []
    for piece in pieces:
        d = piece @ normal - offset
        if d.min() >= 0:
            out.append(piece)
        elif d.max() > 1e-6:
            clipped = hull(piece).trim_by_plane(tuple(normal), offset)
            if clipped.volume() > 1e-12:
                out.append(to_arrays(clipped)[0])
    return out


def cap_centroid(part: m3d.Manifold, normal: np.ndarray, offset: float) -> np.ndarray | None:
    """Area-weighted centroid of the part's cut face, if the face is one region around it."""
    vertices, faces = to_arrays(part)
    on_plane = np.abs(vertices @ normal - offset) < PLANE_TOLERANCE * 10
    cap = faces[on_plane[faces].all(axis=1)]
    if len(cap) == 0:
        return None
    tri = vertices[cap]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    keep = area > 0
    cap, tri, area = cap[keep], tri[keep], area[keep]
    edges = np.concatenate([cap[:, [0, 1]], cap[:, [1, 2]], cap[:, [2, 0]]])
    n = len(vertices)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    if len(np.unique(labels[np.unique(cap)])) != 1:
        return None
    centroid = (tri.mean(axis=1) * area[:, None]).sum(axis=0) / area.sum()
    if not point_in_triangles(centroid, tri):
        return None
    return centroid


def point_in_triangles(point: np.ndarray, triangles: np.ndarray, tol: float = 1e-9) -> bool:
    """Whether a point on the triangles' plane lies inside any of them (barycentric test)."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    v0, v1, v2 = b - a, c - a, point - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    denom = d00 * d11 - d01 * d01
    ok = denom > 0
    v = np.where(ok, (d11 * d20 - d01 * d21) / np.where(ok, denom, 1), -1)
    w = np.where(ok, (d00 * d21 - d01 * d20) / np.where(ok, denom, 1), -1)
    return bool(np.any(ok & (v >= -tol) & (w >= -tol) & (v + w <= 1 + tol)))


def random_cut(tool: Tool, rng: np.random.Generator, tries: int = 20) -> Cut | None:
    for _ in range(tries):
        cut = cut_tool(tool, random_cut_normal(rng), rng.uniform(*CUT_FRACTION))
        if cut is not None:
            return cut
    return None


# --- parts -----------------------------------------------------------------------------------


def role_part(
    tool: Tool, cut: Cut, role: int, scale: float, source: str, construction: int
) -> Candidate:
    """One half of a cut, moved so its attach point is the origin, scaled about it."""
    solid = cut.halves[role].translate(tuple(-cut.joint)).scale((scale, scale, scale))
    pieces = [(p - cut.joint) * scale for p in cut.pieces[role]]
    return Candidate(tool.family, source, solid, pieces, [(construction, role)])


def rescaled(part: Candidate, factor: float) -> Candidate:
    """A copy of a part scaled well out of the cut parts' range: it fills the same role."""
    return Candidate(
        part.family,
        "rescaled",
        part.solid.scale((factor, factor, factor)),
        [p * factor for p in part.pieces],
        list(part.roles),
    )


def free_part(tool: Tool, source: str) -> Candidate:
    """A whole solid as a part that fills no role, origin at its centre of mass."""
    vertices, faces = to_arrays(tool.solid)
    com = _centre_of_mass(vertices, faces)
    return Candidate(
        tool.family, source, tool.solid.translate(tuple(-com)), [p - com for p in tool.pieces]
    )


def _centre_of_mass(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Centroid of a closed triangle mesh's volume (signed tetrahedra about the origin)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return ((a + b + c) / 4.0 * vol[:, None]).sum(axis=0) / vol.sum()


def centre_of_mass(solid: m3d.Manifold) -> np.ndarray:
    return _centre_of_mass(*to_arrays(solid))


# --- fitness ---------------------------------------------------------------------------------


def _shared_construction(a: Candidate, b: Candidate) -> int | None:
    for ca, ra in a.roles:
        for cb, rb in b.roles:
            if ca == cb and ra != rb:
                return ca
    return None


def pair_fitness(
    tool: Tool, joints: list[np.ndarray], candidates: list[Candidate]
) -> dict[tuple[int, int], float]:
    """Volumetric IoU of the reference tool with each pair placed in its roles, else 0.

    The two parts of a construction lie on opposite sides of one plane through the joint
    (scaling about a point of the plane keeps it), so they are disjoint and
    IoU = (|T n A| + |T n B|) / (|T| + |A| + |B| - |T n A| - |T n B|), one boolean per part.
    """
    overlap: dict[tuple[int, int], float] = {}

    def inside(k: int, c: int) -> float:
        if (k, c) not in overlap:
            placed = candidates[k].solid.translate(tuple(joints[c]))
            overlap[(k, c)] = (tool.solid ^ placed).volume()
        return overlap[(k, c)]

    fitness = {}
    for i, j in combinations(range(len(candidates)), 2):
        c = _shared_construction(candidates[i], candidates[j])
        if c is None:
            fitness[(i, j)] = 0.0
            continue
        inter = inside(i, c) + inside(j, c)
        union = tool.volume + candidates[i].solid.volume() + candidates[j].solid.volume() - inter
        fitness[(i, j)] = float(np.clip(inter / union, 0.0, 1.0))
    return fitness


def best_pair(fitness: dict[tuple[int, int], float], margin: float) -> tuple[int, int] | None:
    """The arg-max pair if it is a construction and leads the runner-up by the margin."""
    ranked = sorted(fitness.items(), key=lambda kv: kv[1], reverse=True)
    if not ranked or ranked[0][1] <= 0:
        return None
    if len(ranked) > 1 and ranked[0][1] - ranked[1][1] < margin:
        return None
    return ranked[0][0]


__all__ = [
    "Candidate",
    "Cut",
    "Table",
    "best_pair",
    "centre_of_mass",
    "cut_tool",
    "free_part",
    "pair_fitness",
    "random_cut",
    "rescaled",
    "role_part",
]
