"""The tool library's contract: every tool is one watertight solid of tool size along +x.

Procedural and combination families, the primitive T/L/X/I distractor parts, and user meshes
(repaired, normalised, decomposed by coacd with a content-hash cache, bad files skipped).
"""

from __future__ import annotations

import shutil
import time
import warnings
from pathlib import Path

import manifold3d as m3d
import numpy as np
import pytest
import trimesh
from tcgen.geometry import rotation_between
from tcgen.symmetry import find_symmetry
from tcgen.tools import FAMILIES, PRIMITIVES, load_mesh_library, primitive_part
from tcgen.tools.base import Tool
from tcgen.tools.imported import MeshSkippedWarning

SEEDS = range(50)
TOOL_LENGTH = (0.10, 0.45)
PART_LENGTH = (0.06, 0.25)
REQUIRED = {
    "hammer", "mallet", "axe", "pickaxe", "screwdriver", "spatula", "spoon", "ladle",
    "rake", "hoe", "wrench", "knife", "brush", "scraper", "squeegee",
}  # fmt: skip
REAL_MESH = Path(__file__).parents[3] / "datasets" / "meshes" / "lower_leg3.obj"


def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def assert_watertight(tool: Tool) -> None:
    """One closed body, by manifold3d and by trimesh (vertices merged), volumes agreeing."""
    assert tool.solid.status() == m3d.Error.NoError
    assert len(tool.solid.decompose()) == 1, "the primitives do not all overlap: several bodies"
    vertices, faces = tool.mesh()
    mesh = trimesh.Trimesh(vertices, faces)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert tool.volume > 0
    assert mesh.volume == pytest.approx(tool.volume, rel=1e-6)


def inside(tool: Tool, point) -> bool:
    probe = m3d.Manifold.cube((1e-4, 1e-4, 1e-4), center=True).translate(tuple(point))
    return (tool.solid ^ probe).volume() > 0


def connected_cut_share(tool: Tool, r: np.random.Generator, n: int) -> float:
    """Share of construction-like cuts (20-80% along x, normal within 45 degrees of x) whose
    cut face is one region."""
    lo, hi = tool.bounds
    ok = 0
    for _ in range(n):
        cos = r.uniform(np.cos(np.pi / 4), 1.0)
        az = r.uniform(0, 2 * np.pi)
        normal = np.array([cos, np.sqrt(1 - cos**2) * np.cos(az), np.sqrt(1 - cos**2) * np.sin(az)])
        point = np.array([lo[0] + r.uniform(0.2, 0.8) * (hi[0] - lo[0]), 0.0, 0.0])
        R = rotation_between(normal, np.array([0.0, 0.0, 1.0]))
        T = np.hstack([R, (-R @ point)[:, None]])
        face = tool.solid.transform(T).slice(0.0)
        ok += sum(1 for region in face.decompose() if region.area() > 1e-9) == 1
    return ok / n


# --- procedural and combination families ------------------------------------------------------


def test_catalogue_has_the_required_families_and_the_combinations():
    procedural = [n for n, f in FAMILIES.items() if f.source == "procedural"]
    assert len(procedural) >= 14
    assert set(procedural) >= REQUIRED
    for name in ("combo_T", "combo_L", "combo_X"):
        assert FAMILIES[name].source == "combination"


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_family_makes_watertight_tools_of_tool_size_along_x(name):
    fam = FAMILIES[name]
    r = rng(1000)
    for seed in SEEDS:
        tool = fam.make(rng(seed))
        assert (tool.family, tool.source) == (name, fam.source)
        assert_watertight(tool)
        assert TOOL_LENGTH[0] <= tool.length <= TOOL_LENGTH[1]
        assert abs(tool.bounds[0][0]) < 0.015, "the handle starts near x = 0"
        assert inside(tool, (0.1 * tool.length, 0, 0)), "the handle runs along the x axis"
        assert len(tool.pieces) >= 1 and all(len(p) >= 4 for p in tool.pieces)
        # a substitute (every dimension +-15%) is still a valid tool of tool size
        twin = fam.similar(tool.params, r)
        assert TOOL_LENGTH[0] <= twin.length <= TOOL_LENGTH[1]
        assert len(twin.solid.decompose()) == 1


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_construction_cuts_mostly_meet_one_region(name):
    r = rng(7)
    shares = [connected_cut_share(FAMILIES[name].make(rng(s)), r, 8) for s in range(10)]
    assert np.mean(shares) >= 0.8


def test_solids_of_revolution_are_found_round():
    for name in ("screwdriver", "awl"):
        axis = find_symmetry(FAMILIES[name].make(rng(0)).solid)["axis"]
        assert axis is not None
        np.testing.assert_allclose(np.abs(axis), [1.0, 0.0, 0.0], atol=1e-6)
    assert find_symmetry(FAMILIES["hammer"].make(rng(0)).solid)["axis"] is None


def test_same_seed_same_tool():
    for name, fam in sorted(FAMILIES.items()):
        a, b = fam.make(rng(3)).mesh(), fam.make(rng(3)).mesh()
        np.testing.assert_array_equal(a[0], b[0], err_msg=name)
        np.testing.assert_array_equal(a[1], b[1], err_msg=name)


# --- primitive parts (distractors) ------------------------------------------------------------


def test_primitive_parts_are_watertight_cylinder_parts():
    shapes = set()
    for seed in SEEDS:
        part = primitive_part(rng(seed))
        shape = part.family.removeprefix("primitive_")
        shapes.add(shape)
        assert part.source == "distractor"
        assert_watertight(part)
        assert PART_LENGTH[0] <= part.length <= PART_LENGTH[1]
        assert (find_symmetry(part.solid)["axis"] is not None) == (shape == "I")
    assert shapes == {"I", "T", "L", "X"}
    for shape in "ITLX":
        part = primitive_part(rng(0), shape)
        assert part.family == f"primitive_{shape}"
        assert_watertight(part)
        twin = PRIMITIVES[part.family].similar(part.params, rng(1))
        assert PART_LENGTH[0] <= twin.length <= PART_LENGTH[1]
    np.testing.assert_array_equal(
        primitive_part(rng(5)).mesh()[0], primitive_part(rng(5)).mesh()[0]
    )


# --- user meshes ------------------------------------------------------------------------------


def _open_tube() -> trimesh.Trimesh:
    """A pipe without end caps: holes too big for hole filling, so never watertight."""
    tube = trimesh.creation.cylinder(radius=0.01, height=0.2, sections=24)
    tube.update_faces(np.abs(tube.face_normals[:, 2]) < 0.5)
    tube.remove_unreferenced_vertices()
    return tube


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("meshes")
    shutil.copy(REAL_MESH, d / REAL_MESH.name)
    _open_tube().export(d / "tube.stl")
    (d / "broken.obj").write_bytes(np.random.default_rng(0).bytes(4000))
    (d / "empty.ply").write_bytes(b"")
    (d / "notes.txt").write_text("not a mesh: ignored, not skipped")
    return d


@pytest.fixture(scope="module")
def loaded(mesh_dir, tmp_path_factory):
    """The library loaded twice with a fresh cache: (first, second, seconds each, warnings)."""
    cache = tmp_path_factory.mktemp("cache")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        first = load_mesh_library(mesh_dir, cache=cache)
        t1 = time.perf_counter()
        second = load_mesh_library(mesh_dir, cache=cache)
        t2 = time.perf_counter()
    return first, second, (t1 - t0, t2 - t1), caught, cache


def test_real_non_watertight_mesh_becomes_a_tool(loaded):
    lib = loaded[0]
    raw = trimesh.load(REAL_MESH, force="mesh", process=False, skip_materials=True)
    assert not raw.is_watertight, "the example mesh is stored open (split along UV seams)"
    assert "lower_leg3" in lib.names
    entry = lib.entries[lib.names.index("lower_leg3")]
    lo, hi = np.asarray(entry.solid.bounding_box()[:3]), np.asarray(entry.solid.bounding_box()[3:])
    np.testing.assert_allclose([lo[0], hi[0]], [0.0, 1.0], atol=1e-6)
    assert np.argmax(hi - lo) == 0, "the main axis is +x"
    tool = entry.tool(0.3)
    assert (tool.family, tool.source) == ("lower_leg3", "imported")
    assert_watertight(tool)
    assert tool.length == pytest.approx(0.3, rel=1e-6)
    assert tool.pieces and all(len(p) >= 4 for p in tool.pieces)
    pts = np.concatenate(tool.pieces)
    assert pts.min(axis=0)[0] > -0.01 and pts.max(axis=0)[0] < 0.31, "pieces scaled with the solid"


def test_open_mesh_gets_the_union_of_its_convex_pieces_as_solid(loaded):
    lib = loaded[0]
    entry = lib.entries[lib.names.index("tube")]
    assert not entry.watertight
    assert_watertight(entry.tool(0.2))


def test_unusable_files_are_skipped_with_a_message_naming_them(loaded, mesh_dir):
    lib, _, _, caught, _ = loaded
    skipped = {p.name: reason for p, reason in lib.skipped}
    assert set(skipped) == {"broken.obj", "empty.ply"}
    assert "notes" not in " ".join(lib.names)
    messages = [str(w.message) for w in caught if issubclass(w.category, MeshSkippedWarning)]
    assert any("broken.obj" in m for m in messages)
    with pytest.warns(MeshSkippedWarning) as again:
        load_mesh_library(mesh_dir, cache=loaded[4])
    assert any("broken.obj" in str(w.message) for w in again)


def test_coacd_cache_is_used_on_the_second_load(loaded):
    first, second, (t_first, t_second), _, cache = loaded
    assert not any(e.from_cache for e in first.entries)
    assert all(e.from_cache for e in second.entries)
    assert len(list((cache / "coacd").glob("*.npz"))) == len(first.entries)
    assert t_second < t_first / 3
    for a, b in zip(first.entries, second.entries, strict=True):
        assert a.sha256 == b.sha256
        for pa, pb in zip(a.pieces, b.pieces, strict=True):
            np.testing.assert_array_equal(pa, pb)


def test_mesh_library_make_is_deterministic_and_tool_sized(loaded):
    lib = loaded[1]
    for seed in range(10):
        a, b = lib.make(rng(seed)), lib.make(rng(seed))
        assert a.family == b.family
        np.testing.assert_array_equal(a.mesh()[0], b.mesh()[0])
        assert 0.15 <= a.length <= 0.40
    fam = lib.families()["lower_leg3"]
    assert fam.source == "imported"
    twin = fam.similar(fam.make(rng(0)).params, rng(1))
    assert twin.family == "lower_leg3"
    assert 0.15 * 0.85 <= twin.length <= 0.40 * 1.15


def test_missing_folder_and_empty_library_are_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_mesh_library(tmp_path / "nope")
    empty = load_mesh_library(tmp_path, cache=tmp_path / "cache")
    assert len(empty) == 0
    with pytest.raises(ValueError, match="no usable mesh"):
        empty.make(rng(0))
