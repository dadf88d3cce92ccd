"""What every tool is: a watertight solid plus the exact convex pieces that make it up.

Procedural tools are unions of convex primitives, so their collision shapes are exact: each
primitive is one convex piece, and a plane cut of a convex piece is still convex. Imported
meshes get their pieces from coacd instead. Every tool lies in its own frame with its main axis
along +x, so a cut "within 45 degrees of the main axis" means within 45 degrees of x.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import manifold3d as m3d
import numpy as np

from ..geometry import rotation_between

CIRCLE_SEGMENTS = 24


def to_arrays(solid: m3d.Manifold) -> tuple[np.ndarray, np.ndarray]:
    """(vertices float64 (N, 3), faces int64 (M, 3)) of a manifold."""
    mesh = solid.to_mesh64()  # double precision: cut faces must lie on their plane to 1e-7
    return np.asarray(mesh.vert_properties[:, :3], dtype=np.float64), np.asarray(
        mesh.tri_verts, dtype=np.int64
    )


def from_arrays(vertices: np.ndarray, faces: np.ndarray) -> m3d.Manifold:
    """A manifold from a watertight triangle mesh; raises ValueError if it is not one."""
    mesh = m3d.Mesh(
        vert_properties=np.ascontiguousarray(vertices, dtype=np.float32),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
    )
    solid = m3d.Manifold(mesh)
    if solid.status() != m3d.Error.NoError:
        raise ValueError(f"mesh is not a closed manifold ({solid.status().name})")
    return solid


def hull(points: np.ndarray) -> m3d.Manifold:
    """Convex hull of points as a manifold."""
    return m3d.Manifold.hull_points(np.ascontiguousarray(points, dtype=np.float64))


@dataclass
class Tool:
    """A tool in its own frame (main axis +x), ready to be cut.

    `joint_x` is set for the paper's model-combination tools: cut square there, the two parts
    are the T/L/X/I parts the tool was combined from.
    """

    family: str
    source: str
    solid: m3d.Manifold
    pieces: list[np.ndarray]
    params: dict[str, float] = field(default_factory=dict)
    joint_x: float | None = None  # where a model-combination tool's two parts meet, on x

    @property
    def volume(self) -> float:
        return float(self.solid.volume())

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        box = self.solid.bounding_box()
        return np.asarray(box[:3]), np.asarray(box[3:])

    @property
    def length(self) -> float:
        lo, hi = self.bounds
        return float(hi[0] - lo[0])

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        return to_arrays(self.solid)


class Builder:
    """Collects convex primitives; `build` unions them into one watertight tool."""

    def __init__(self) -> None:
        self._solids: list[m3d.Manifold] = []

    def _add(self, solid: m3d.Manifold, rotation: np.ndarray | None, center) -> Builder:
        if rotation is not None:
            T = np.eye(4)[:3]
            T[:3, :3] = rotation
            solid = solid.transform(T)
        self._solids.append(solid.translate(tuple(float(c) for c in center)))
        return self

    def box(self, size, center=(0, 0, 0), rotation: np.ndarray | None = None) -> Builder:
        """A box of the given (x, y, z) size centred at `center`."""
        return self._add(m3d.Manifold.cube(tuple(map(float, size)), center=True), rotation, center)

    def cylinder(
        self,
        radius: float,
        length: float,
        center=(0, 0, 0),
        axis: str = "x",
        radius_end: float | None = None,
        segments: int = CIRCLE_SEGMENTS,
    ) -> Builder:
        """A cylinder (a cone frustum if `radius_end` is given) along a principal axis."""
        solid = m3d.Manifold.cylinder(
            float(length),
            float(radius),
            float(radius if radius_end is None else radius_end),
            segments,
            True,
        )
        return self._add(solid, _AXIS_FROM_Z[axis], center)

    def sphere(self, radius: float, center=(0, 0, 0), segments: int = 16) -> Builder:
        return self._add(m3d.Manifold.sphere(float(radius), segments), None, center)

    def ellipsoid(self, radii, center=(0, 0, 0), segments: int = 16) -> Builder:
        """An axis-aligned ellipsoid (a squashed sphere: spoon and ladle bowls, still convex)."""
        solid = m3d.Manifold.sphere(1.0, segments).scale(tuple(map(float, radii)))
        return self._add(solid, None, center)

    def rod(
        self,
        start,
        end,
        radius: float,
        radius_end: float | None = None,
        segments: int = CIRCLE_SEGMENTS,
    ) -> Builder:
        """A cylinder (or frustum) from point `start` to point `end`, for bars off the axes."""
        a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
        solid = m3d.Manifold.cylinder(
            float(np.linalg.norm(b - a)),
            float(radius),
            float(radius if radius_end is None else radius_end),
            segments,
            True,
        )
        return self._add(solid, rotation_between(np.array([0.0, 0, 1]), b - a), (a + b) / 2)

    def hull_of(self, points: np.ndarray) -> Builder:
        """Any convex solid, given by points on it (wedges, blades, spoon bowls)."""
        return self._add(hull(points), None, (0, 0, 0))

    def build(
        self,
        family: str,
        params: dict[str, float],
        source: str = "procedural",
    ) -> Tool:
        solid = m3d.Manifold.batch_boolean(self._solids, m3d.OpType.Add)
        pieces = [to_arrays(s)[0] for s in self._solids]
        return Tool(family, source, solid, pieces, dict(params))


_AXIS_FROM_Z = {
    "z": None,
    "x": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
    "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
}


@dataclass(frozen=True)
class Family:
    """A procedural tool family: random parameters in realistic ranges, and the build from them.

    Keeping the two apart is what makes "a similar part" possible: a substitute is the same
    family built from slightly perturbed parameters.
    """

    name: str
    sample: Callable[[np.random.Generator], dict[str, float]]
    build: Callable[[dict[str, float]], Tool]
    source: str = "procedural"

    def make(self, rng: np.random.Generator) -> Tool:
        return self.build(self.sample(rng))

    def similar(self, params: dict[str, float], rng: np.random.Generator, spread=0.15) -> Tool:
        """The same family with every dimension scaled by up to +-spread."""
        keys = sorted(params)
        factors = rng.uniform(1 - spread, 1 + spread, size=len(keys))
        return self.build({k: params[k] * f for k, f in zip(keys, factors, strict=True)})


FAMILIES: dict[str, Family] = {}


def family(name: str, sample: Callable[[np.random.Generator], dict[str, float]], **kw):
    """Decorator registering a build function as a procedural family."""

    def register(build: Callable[[dict[str, float]], Tool]) -> Callable[[dict[str, float]], Tool]:
        FAMILIES[name] = Family(name, sample, build, **kw)
        return build

    return register
