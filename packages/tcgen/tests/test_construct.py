"""Cutting tools into parts and scoring pairs: exact geometry, checked with trimesh."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from tcgen.construct import (
    MAX_CUT_ANGLE,
    PLANE_TOLERANCE,
    best_pair,
    pair_fitness,
    point_in_triangles,
    random_cut,
    rescaled,
    role_part,
)
from tcgen.tools import FAMILIES
from tcgen.tools.base import to_arrays


def _trimesh(solid) -> trimesh.Trimesh:
    vertices, faces = to_arrays(solid)
    return trimesh.Trimesh(vertices, faces, process=False)


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_cut_parts_are_watertight_and_add_up(name):
    rng = np.random.default_rng(11)
    for _ in range(5):
        tool = FAMILIES[name].make(rng)
        cut = random_cut(tool, rng)
        assert cut is not None, f"{name}: no usable cut"
        assert np.degrees(np.arccos(cut.normal[0])) <= np.degrees(MAX_CUT_ANGLE) + 1e-9
        halves = [_trimesh(h) for h in cut.halves]
        assert all(h.is_watertight for h in halves)
        total = sum(h.volume for h in halves)
        assert abs(total - tool.volume) <= 0.01 * tool.volume
        # the attach point lies on the cut face of both halves
        for half in halves:
            on_plane = np.abs(half.vertices @ cut.normal - cut.offset) < 10 * PLANE_TOLERANCE
            cap = half.faces[on_plane[half.faces].all(axis=1)]
            assert abs(cut.joint @ cut.normal - cut.offset) < PLANE_TOLERANCE
            assert point_in_triangles(cut.joint, half.vertices[cap])


def test_scaling_is_about_the_attach_point_and_keeps_it_on_the_cut_face():
    rng = np.random.default_rng(2)
    tool = FAMILIES["hammer"].make(rng)
    cut = random_cut(tool, rng)
    part = role_part(tool, cut, 0, 1.2, "cut", 0)
    mesh = _trimesh(part.solid)
    assert mesh.is_watertight
    np.testing.assert_allclose(mesh.volume, 1.2**3 * _trimesh(cut.halves[0]).volume, rtol=1e-9)
    on_plane = np.abs(mesh.vertices @ cut.normal) < 1e-6  # origin = attach point, on the plane
    assert point_in_triangles(np.zeros(3), mesh.vertices[mesh.faces[on_plane[mesh.faces].all(1)]])


def test_fitness_is_one_for_an_unscaled_construction_and_zero_across_constructions():
    rng = np.random.default_rng(5)
    tool = FAMILIES["axe"].make(rng)
    first, second = random_cut(tool, rng), random_cut(tool, rng)
    parts = [
        role_part(tool, first, 0, 1.0, "cut", 0),
        role_part(tool, first, 1, 1.0, "cut", 0),
        role_part(tool, second, 1, 1.0, "second_cut", 1),
    ]
    parts.append(rescaled(parts[0], 1.5))
    fitness = pair_fitness(tool, [first.joint, second.joint], parts)
    assert fitness[(0, 1)] == pytest.approx(1.0, abs=1e-9)
    assert fitness[(0, 2)] == 0.0  # two roles, but of different constructions
    assert fitness[(1, 2)] == 0.0  # same role twice
    assert 0.0 < fitness[(1, 3)] < 0.9  # the rescaled copy fills role 0 of the first cut
    assert best_pair(fitness, 0.05) == (0, 1)
    assert best_pair({(0, 1): 0.8, (0, 2): 0.77}, 0.05) is None  # no clear winner
