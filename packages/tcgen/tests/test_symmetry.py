"""Symmetries found from the geometry: hand-made solids with known groups, and on generated
tables every listed turn holds and no principal-axis flip that holds is missed."""

from __future__ import annotations

import manifold3d as m3d
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tcgen.config import GeneratorConfig
from tcgen.library import tool_library
from tcgen.symmetry import MAX_GROUP, _closure, covers, find_symmetry, principal_frame, self_iou
from tcgen.table import draw_table
from tcgen.tools.base import Builder


def _turns(sym) -> list[np.ndarray]:
    return [Rotation.from_quat(q).as_matrix() for q in sym["turns"]]


def _assert_turns_hold(solid: m3d.Manifold, sym, min_iou: float = 0.95) -> None:
    centre = np.asarray(sym["center"])
    for R in _turns(sym):
        assert self_iou(solid, R, centre) >= min_iou
    if sym["axis"] is not None:
        for degrees in (13.0, 77.0, 160.0):
            R = Rotation.from_rotvec(np.deg2rad(degrees) * np.asarray(sym["axis"])).as_matrix()
            assert self_iou(solid, R, centre) >= min_iou


def test_a_cylinder_is_round_and_turns_end_for_end():
    rod = m3d.Manifold.cylinder(0.2, 0.02, 0.02, 24).translate((0.1, 0.0, -0.1))
    sym = find_symmetry(rod)
    np.testing.assert_allclose(np.abs(sym["axis"]), [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(sym["center"], [0.1, 0.0, 0.0], atol=1e-6)
    assert len(sym["turns"]) == 1  # the flip; with the axis it stands for every perpendicular one
    _assert_turns_hold(rod, sym)


def test_a_cone_is_round_but_has_no_flip():
    cone = m3d.Manifold.cylinder(0.2, 0.03, 0.005, 24)
    sym = find_symmetry(cone)
    assert sym["axis"] is not None and sym["turns"] == []


def test_a_box_has_three_flips_and_no_axis():
    box = m3d.Manifold.cube((0.3, 0.05, 0.02), center=True)
    sym = find_symmetry(box)
    assert sym["axis"] is None
    assert len(sym["turns"]) == 3
    for k in range(3):
        flip = Rotation.from_rotvec(np.pi * np.eye(3)[k]).as_matrix()
        assert covers(sym, flip)
    _assert_turns_hold(box, sym)


def test_a_square_rod_has_quarter_turns_and_four_flips():
    rod = m3d.Manifold.cube((0.3, 0.03, 0.03), center=True)
    sym = find_symmetry(rod)
    assert sym["axis"] is None
    # about its length: 90, 180, 270; across it: the two face normals and the two diagonals
    assert len(sym["turns"]) == 7
    quarter = Rotation.from_rotvec(np.pi / 2 * np.array([1.0, 0, 0])).as_matrix()
    assert covers(sym, quarter)
    _assert_turns_hold(rod, sym)


def test_a_hammer_shape_keeps_only_its_flip_through_head_and_handle():
    # handle along x, a head across it at one end that sticks out further on one side
    hammer = (
        Builder()
        .cylinder(0.012, 0.25, center=(0.125, 0, 0), axis="x")
        .box((0.03, 0.10, 0.03), center=(0.25, 0.02, 0))
        .build("hammer", {})
    ).solid
    sym = find_symmetry(hammer)
    assert sym["axis"] is None
    assert len(sym["turns"]) <= 1
    _assert_turns_hold(hammer, sym)


def test_the_threshold_is_a_config_field_and_lower_finds_more():
    # a box whose ends differ a little: end-for-end it keeps a self-IoU of about 0.9
    solid = m3d.Manifold.cube((0.3, 0.04, 0.04), center=True) + m3d.Manifold.cube(
        (0.03, 0.044, 0.044), center=True
    ).translate((0.14, 0, 0))
    end_for_end = Rotation.from_rotvec([0.0, 0.0, np.pi]).as_matrix()
    assert 0.85 < self_iou(solid, end_for_end, principal_frame(solid)[0]) < 0.99
    assert not covers(find_symmetry(solid, 0.99), end_for_end)
    assert covers(find_symmetry(solid, 0.85), end_for_end)
    with pytest.raises(ValueError, match="symmetry_iou"):
        GeneratorConfig(symmetry_iou=1.0)


def test_the_same_mesh_gives_the_same_answer():
    solid = m3d.Manifold.cube((0.3, 0.05, 0.02), center=True).rotate((10.0, 20.0, 30.0))
    assert find_symmetry(solid) == find_symmetry(solid)
    copy = m3d.Manifold(solid.to_mesh())
    np.testing.assert_allclose(
        find_symmetry(copy)["turns"], find_symmetry(solid)["turns"], atol=1e-6
    )


@pytest.fixture(scope="module")
def tables():
    config, library = GeneratorConfig(), tool_library(None)
    out = []
    for seed in range(8):
        rng = np.random.default_rng([5, seed])
        tool = library.reference(rng)
        table = draw_table(
            rng, tool, 4, config.margin, config.min_fitness, library.other, library.primitive
        )
        if table is not None:
            out.append(table)
    return out


def test_no_principal_flip_that_holds_is_missed(tables):
    """The issue's goal: a 180-degree turn about a principal axis through the centre of volume
    with self-IoU >= 0.95 is always covered; and every listed turn holds."""
    checked = 0
    for table in tables:
        for solid in [table.tool.solid, *(c.solid for c in table.candidates)]:
            sym = find_symmetry(solid)
            centre, axes = principal_frame(solid)
            for k in range(3):
                flip = Rotation.from_rotvec(np.pi * axes[:, k]).as_matrix()
                if self_iou(solid, flip, centre) >= 0.95:
                    assert covers(sym, flip)
                    checked += 1
            _assert_turns_hold(solid, sym)
    assert checked > 0


class _EveryTurnHolds:
    """A checker for which every turn holds, as a very low threshold would have it."""

    def holds(self, R: np.ndarray) -> bool:
        return True


def test_turns_that_close_into_no_group_stop_at_the_largest_one():
    """A 3-fold turn about one axis and a 4-fold about a perpendicular one, both let through by a
    low threshold, generate no finite group: the closure stops at MAX_GROUP turns (it ran without
    end on a part at --symmetry-iou 0.85), while a true group closes by itself."""
    third = Rotation.from_rotvec([2 * np.pi / 3, 0, 0]).as_matrix()
    quarter = Rotation.from_rotvec([0, np.pi / 2, 0]).as_matrix()
    assert len(_closure(_EveryTurnHolds(), [third, quarter])) == MAX_GROUP
    assert len(_closure(_EveryTurnHolds(), [quarter])) == 3  # the square's other turns
    cube = _closure(
        _EveryTurnHolds(), [quarter, Rotation.from_rotvec([np.pi / 2, 0, 0]).as_matrix()]
    )
    assert len(cube) == 23  # the octahedral group but the identity


def test_a_part_round_about_one_axis_keeps_all_48_of_its_turns():
    """A 3- and a 4-fold turn about one axis and flips across it 22.5 degrees apart (what
    `_finite_group` tries for a part round about z) close into D24, 24 turns of 15 degrees and 24
    half turns: every one is listed (a cap at the octahedral group's 24 cut such parts' labels
    short, 2 of the reference runs' 2,000 training samples)."""
    about_z = [Rotation.from_rotvec([0, 0, a]).as_matrix() for a in (np.pi / 2, 2 * np.pi / 3)]
    flips = [
        Rotation.from_rotvec(np.pi * np.array([np.cos(p), np.sin(p), 0.0])).as_matrix()
        for p in (0.0, np.pi / 8)
    ]
    group = _closure(_EveryTurnHolds(), about_z + flips)
    assert len(group) == 47  # D24 but the identity
    angles = sorted(
        round(np.degrees(Rotation.from_matrix(R).magnitude()))
        for R in group
        if abs(R[2, 2] - 1) < 1e-9
    )
    assert angles == sorted([15 * k for k in range(1, 13)] + [15 * k for k in range(1, 12)])
