"""User meshes (`--meshes DIR`): loaded once, repaired, normalised, decomposed with coacd.

Scanned and downloaded meshes are often not watertight, so each file goes through:

1. load (a scene is concatenated into one mesh), keep only the geometry;
2. repair: merge vertices, drop degenerate and duplicate faces, fix normals, fill holes;
3. normalise: centre, turn the principal axis of the surface (PCA of its second moments) onto
   +x with the bulkier end at +x (where procedural tools have their heads), scale to unit
   length along x, and shift so that x runs from 0 to 1;
4. collision pieces by coacd (fast settings, fixed seed), cached as .npz under
   `$TCGEN_CACHE` (default `~/.cache/tcgen`) by the sha256 of the file's bytes, since it is
   by far the slowest step (about a second a mesh);
5. the solid: the repaired mesh itself where it is watertight, otherwise the union of the
   coacd hulls, which is watertight by construction.

A file that cannot be used is skipped with a warning that names it and says why; it never
takes the whole library (or job) down. `MeshLibrary.skipped` keeps the list.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import coacd
import manifold3d as m3d
import numpy as np
import trimesh

from .base import Family, Tool, from_arrays, hull

log = logging.getLogger(__name__)

SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf")
LENGTH_RANGE = (0.15, 0.40)  # metres along the main axis, drawn per tool
COACD_SETTINGS = {
    "threshold": 0.08,
    "max_convex_hull": 16,
    "preprocess_mode": "auto",
    "preprocess_resolution": 50,
    "resolution": 1000,
    "mcts_nodes": 10,
    "mcts_iterations": 60,
    "mcts_max_depth": 2,
    "decimate": True,  # at most max_ch_vertex points a hull keeps pybullet's shapes light
    "max_ch_vertex": 64,
    "seed": 0,
}
# Bump when normalisation or the cache layout changes: pieces are stored in the normalised frame.
CACHE_VERSION = 1
MIN_VOLUME = 1e-6  # of the unit-length mesh (a 1 x 1 mm needle, 1 m long, is about this)
MIN_FACES = 4
MAX_BODIES = 16  # scans carry floating debris: keep the largest bodies only
MIN_BODY_AREA = 0.01  # share of the surface below which a separate body is debris


class MeshSkippedWarning(UserWarning):
    """A user mesh file that cannot be used; the message names the file and the reason."""


class MeshError(ValueError):
    """Why one mesh file cannot be used (caught per file: it skips the file, nothing else)."""


def cache_dir() -> Path:
    """Where coacd results live: `$TCGEN_CACHE`, else `~/.cache/tcgen`."""
    root = os.environ.get("TCGEN_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "tcgen"


def _settings_tag() -> str:
    text = json.dumps({"v": CACHE_VERSION, "coacd": COACD_SETTINGS}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


@dataclass
class MeshEntry:
    """One usable mesh, normalised to unit length along +x (x from 0 to 1)."""

    name: str
    path: Path
    sha256: str
    solid: m3d.Manifold
    pieces: list[np.ndarray]
    watertight: bool  # True: the solid is the repaired mesh; False: the union of coacd hulls
    from_cache: bool

    def tool(self, length: float) -> Tool:
        """The mesh as a tool `length` metres long; solid and pieces scaled together."""
        s = float(length)
        return Tool(
            self.name,
            "imported",
            self.solid.scale((s, s, s)),
            [p * s for p in self.pieces],
            {"length": s},
        )


@dataclass
class MeshLibrary:
    """Every usable mesh of a folder, in file-name order, plus the files that were skipped."""

    directory: Path
    entries: list[MeshEntry] = field(default_factory=list)
    skipped: list[tuple[Path, str]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def names(self) -> list[str]:
        return [e.name for e in self.entries]

    def make(self, rng: np.random.Generator) -> Tool:
        """A random mesh at a random length in LENGTH_RANGE (two draws from `rng`)."""
        if not self.entries:
            raise ValueError(f"no usable mesh in {self.directory}")
        entry = self.entries[int(rng.integers(len(self.entries)))]
        return entry.tool(rng.uniform(*LENGTH_RANGE))

    def families(self) -> dict[str, Family]:
        """Each mesh as a `Family` (params {"length": metres}), so `similar` works on it too."""
        return {e.name: _family_of(e) for e in self.entries}


def _family_of(entry: MeshEntry) -> Family:
    def sample(rng: np.random.Generator) -> dict[str, float]:
        return {"length": float(rng.uniform(*LENGTH_RANGE))}

    return Family(entry.name, sample, lambda p: entry.tool(p["length"]), source="imported")


def load_mesh_library(directory: str | Path, cache: Path | None = None) -> MeshLibrary:
    """Load every mesh file under `directory` (sorted by path), skipping unusable ones.

    Files with other suffixes (a README, .mtl, textures) are ignored silently; a mesh file that
    cannot be used is recorded in `skipped` and reported by a `MeshSkippedWarning`.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"mesh folder {directory} does not exist")
    cache = cache_dir() if cache is None else Path(cache)
    library = MeshLibrary(directory)
    files = sorted(
        (p for p in directory.rglob("*") if p.suffix.lower() in SUFFIXES and p.is_file()),
        key=lambda p: p.relative_to(directory).as_posix(),
    )
    seen: set[str] = set()
    for path in files:
        if any(part.startswith(".") for part in path.relative_to(directory).parts):
            continue
        try:
            name = path.stem if path.stem not in seen else f"{path.stem}_{path.suffix[1:]}"
            entry = load_mesh(path, name, cache)
        except Exception as err:  # one bad file must never stop the others
            reason = str(err) if isinstance(err, MeshError) else f"{type(err).__name__}: {err}"
            library.skipped.append((path, reason))
            message = f"skipping mesh {path}: {reason}"
            log.warning(message)
            warnings.warn(message, MeshSkippedWarning, stacklevel=2)
            continue
        seen.add(name)
        library.entries.append(entry)
    return library


def load_mesh(path: Path, name: str, cache: Path) -> MeshEntry:
    """One file to a normalised entry; raises MeshError (or anything) if it cannot be used."""
    data = path.read_bytes()
    if not data:
        raise MeshError("empty file")
    digest = hashlib.sha256(data).hexdigest()
    mesh = repair(read_mesh(data, path))
    mesh = normalise(mesh)
    pieces, from_cache = convex_pieces(mesh, digest, cache)
    solid, watertight = None, False
    if mesh.is_watertight:
        solid = _solid_of(mesh)
        watertight = solid is not None
    if solid is None:
        solid = m3d.Manifold.batch_boolean([hull(p) for p in pieces], m3d.OpType.Add)
    if solid.status() != m3d.Error.NoError or solid.volume() < MIN_VOLUME:
        raise MeshError(f"no solid volume after repair (volume {solid.volume():.3g})")
    return MeshEntry(name, path, digest, solid, pieces, watertight, from_cache)


def read_mesh(data: bytes, path: Path) -> trimesh.Trimesh:
    """The file's geometry as one triangle mesh (scenes concatenated, materials dropped)."""
    suffix = path.suffix.lower()[1:]
    if suffix == "obj":
        # OBJ is text; trimesh needs an optional charset package for anything but UTF-8
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            data = data.decode("latin-1").encode("utf-8")
    try:
        loaded = trimesh.load(
            io.BytesIO(data),
            file_type=suffix,
            force="mesh",
            process=False,
            skip_materials=True,
            resolver=trimesh.resolvers.FilePathResolver(str(path)),
        )
    except ModuleNotFoundError as err:  # trimesh fell back to guessing a text encoding
        raise MeshError(f"not a readable {suffix.upper()} file") from err
    except Exception as err:
        raise MeshError(f"not a readable {suffix.upper()} file ({err})") from err
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError("no triangles in the file")
    return trimesh.Trimesh(
        np.asarray(loaded.vertices, dtype=np.float64),
        np.asarray(loaded.faces, dtype=np.int64),
        process=False,
    )


def repair(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Merge, clean and close what can be closed; the result may still have holes."""
    if not np.isfinite(mesh.vertices).all():
        good = np.isfinite(mesh.vertices).all(axis=1)
        mesh.update_faces(good[mesh.faces].all(axis=1))
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) < MIN_FACES:
        raise MeshError(f"only {len(mesh.faces)} non-degenerate faces")
    trimesh.repair.fix_normals(mesh)
    trimesh.repair.fill_holes(mesh)
    bodies = _bodies(mesh)
    if len(bodies) > 1:
        area = np.array([b.area for b in bodies])
        keep = [b for b, a in zip(bodies, area, strict=True) if a >= MIN_BODY_AREA * area.sum()]
        keep = sorted(keep, key=lambda b: -b.area)[:MAX_BODIES]
        if len(keep) < len(bodies):
            mesh = trimesh.util.concatenate(keep)
    return mesh


def _bodies(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """Connected pieces of the surface (by shared edges), each its own mesh."""
    if mesh.body_count <= 1:
        return [mesh]
    return list(mesh.split(only_watertight=False))


def normalise(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Main axis onto +x, bulkier end at +x, unit length along x, x from 0, y and z centred."""
    v, tri = mesh.vertices, mesh.vertices[mesh.faces]
    area = mesh.area_faces
    if area.sum() <= 0:
        raise MeshError("zero surface area")
    # exact first and second moments of the surface: robust to holes, unlike volume moments
    centre = (tri.mean(axis=1) * area[:, None]).sum(axis=0) / area.sum()
    d = tri - centre
    s = d.sum(axis=1)
    second = np.einsum("f,fij,fik->jk", area, d, d) + np.einsum("f,fj,fk->jk", area, s, s)
    _, vectors = np.linalg.eigh(second / 12)
    axes = vectors[:, ::-1].T.copy()  # rows: main, middle, least spread
    for k in (0, 1):
        proj = (v - centre) @ axes[k]
        if proj.max() > -proj.min():  # the far end is the thin one: turn it to -x (-y)
            axes[k] = -axes[k]
    axes[2] = np.cross(axes[0], axes[1])
    local = (v - centre) @ axes.T
    extent = float(np.ptp(local[:, 0]))
    if not extent > 1e-12:
        raise MeshError("zero length along its main axis")
    local /= extent
    local[:, 0] -= local[:, 0].min()
    if hull(local).volume() < MIN_VOLUME:
        raise MeshError("degenerate: flat or zero volume")
    return trimesh.Trimesh(local, mesh.faces.copy(), process=False)


def convex_pieces(mesh: trimesh.Trimesh, digest: str, cache: Path) -> tuple[list[np.ndarray], bool]:
    """coacd hulls (vertex arrays) of the normalised mesh; (pieces, whether from the cache)."""
    file = cache / "coacd" / f"{digest}-{_settings_tag()}.npz"
    if file.is_file():
        try:
            with np.load(file) as z:
                points, counts = z["points"], z["counts"]
            return list(np.split(points, np.cumsum(counts)[:-1])), True
        except Exception as err:  # a damaged cache file is recomputed, not fatal
            log.warning("ignoring unreadable coacd cache %s: %s", file, err)
    coacd.set_log_level("error")
    # one body at a time: coacd on overlapping bodies (a scene of parts) can take minutes
    bodies = _bodies(mesh)
    settings = dict(COACD_SETTINGS)
    settings["max_convex_hull"] = max(1, COACD_SETTINGS["max_convex_hull"] // len(bodies))
    parts = []
    for body in bodies:
        try:
            parts += coacd.run_coacd(coacd.Mesh(body.vertices, body.faces), **settings)
        except Exception as err:
            raise MeshError(f"coacd failed ({err})") from err
    pieces = [np.asarray(p[0], dtype=np.float64) for p in parts if len(p[0]) >= 4]
    pieces = [p for p in pieces if hull(p).volume() > 0]
    if not pieces:
        raise MeshError("coacd found no convex pieces")
    _store(file, pieces)
    return pieces, False


def _store(file: Path, pieces: list[np.ndarray]) -> None:
    """Write atomically (temp name, then rename): workers may load the same mesh at once."""
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        tmp = file.with_name(f"{file.stem}.{os.getpid()}.tmp.npz")
        np.savez(tmp, points=np.concatenate(pieces), counts=[len(p) for p in pieces])
        os.replace(tmp, file)
    except OSError as err:
        log.warning("could not cache coacd pieces in %s: %s", file, err)


def _solid_of(mesh: trimesh.Trimesh) -> m3d.Manifold | None:
    """The watertight mesh as a manifold, bodies unioned (overlapping shells are common)."""
    try:
        solids = [from_arrays(b.vertices, b.faces) for b in _bodies(mesh)]
    except ValueError:
        return None
    solid = m3d.Manifold.batch_boolean(solids, m3d.OpType.Add) if len(solids) > 1 else solids[0]
    return solid if solid.volume() >= MIN_VOLUME else None
