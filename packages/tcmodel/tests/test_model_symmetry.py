"""Symmetric parts and tools on hand-made shapes: the equivalent labels build the same tool, and
the losses and metrics forgive exactly those (a rod flipped end for end, a cylinder about its
axis, a box with three half turns, a tool's half turn shared by both parts)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from tcmodel.model.losses import geometry_losses
from tcmodel.symmetry import (
    PartLabel,
    Symmetry,
    SymmetryError,
    match_pair,
    match_part,
    part_equivalents,
    tool_turns,
)

HALF_X, HALF_Y, HALF_Z = [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]
ROD = 0.2  # metres; the rod's frame has its origin at one end (its attach point), x along it
ROD_SYM = {"center": [ROD / 2, 0.0, 0.0], "axis": None, "turns": [HALF_Z]}
CYLINDER_SYM = {"center": [0.0, 0.0, 0.05], "axis": [0.0, 0.0, 1.0], "turns": []}
BOX_SYM = {"center": [0.0, 0.0, 0.0], "axis": None, "turns": [HALF_X, HALF_Y, HALF_Z]}


def rot(axis, deg):
    return Rotation.from_rotvec(
        np.radians(deg) * np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    )


# a part lying on the table (camera frame) and the label that puts it into the tool
POSE_R = rot([0.3, -0.2, 1.0], 50)
POSE_T = np.array([0.05, -0.02, 1.0])
Q_LABEL = rot([1.0, 0.4, 0.2], 70)
JOINT = np.array([0.1, 0.1, 0.9])  # where the part's attach point goes in the tool


def built(vertices_obj, q, p):
    """Where the part's vertices end up in the tool when built with the label (q, p)."""
    cam = POSE_R.apply(vertices_obj) + POSE_T
    return Rotation.from_quat(q).apply(cam - p) + JOINT


def same_set(a, b, tol=1e-9):
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return bool((d.min(1) < tol).all() and (d.min(0) < tol).all())


def box_corners(center, half):
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return np.asarray(center) + signs * np.asarray(half)


@pytest.mark.parametrize(
    ("symmetry", "vertices", "point_obj"),
    [
        # a square rod: flipped end for end about its middle, its attach end goes to the other end
        (ROD_SYM, box_corners([ROD / 2, 0, 0], [ROD / 2, 0.01, 0.01]), [0.0, 0.0, 0.0]),
        # a cylinder (a ring of 72 points each end) about its axis, attach point off the axis
        (
            CYLINDER_SYM,
            np.array(
                [
                    [0.03 * math.cos(a), 0.03 * math.sin(a), z]
                    for a in np.arange(72) * 2 * math.pi / 72
                    for z in (0.0, 0.1)
                ]
            ),
            [0.03, 0.0, 0.1],
        ),
        # a box of three different sides, attach point on one face
        (BOX_SYM, box_corners([0, 0, 0], [0.05, 0.02, 0.01]), [0.05, 0.0, 0.0]),
    ],
)
def test_every_equivalent_label_builds_the_same_tool(symmetry, vertices, point_obj):
    p = POSE_R.apply(point_obj) + POSE_T
    quats, points = part_equivalents(
        Q_LABEL.as_quat(), p, POSE_T, POSE_R.as_quat(), Symmetry.parse(symmetry)
    )
    assert np.array_equal(quats[0], Q_LABEL.as_quat()) and np.array_equal(points[0], p)
    reference = built(vertices, quats[0], points[0])
    for q, pt in zip(quats, points, strict=True):
        assert same_set(built(vertices, q, pt), reference, tol=1e-9)
    distinct = {tuple(np.round(pt, 9)) for pt in points}
    if symmetry is ROD_SYM:  # the rod's attach point moves to its other end
        assert len(quats) == 2
        assert np.allclose(points[1], POSE_R.apply([ROD, 0, 0]) + POSE_T)
    if symmetry is CYLINDER_SYM:  # 72 steps about the axis: the off-axis point walks around
        assert len(quats) == 72 and len(distinct) == 72
    if symmetry is BOX_SYM:
        assert len(quats) == 4 and len(distinct) == 2  # the flips about x keep the face centre


def test_rod_flip_is_forgiven_and_180_degrees_wraps_around():
    label = PartLabel(Q_LABEL.as_quat(), POSE_T, POSE_T, POSE_R.as_quat(), Symmetry.parse(ROD_SYM))
    flip_cam = POSE_R * Rotation.from_quat(HALF_Z) * POSE_R.inv()  # the flip, camera frame
    flipped = Q_LABEL * flip_cam.inv()
    angle, point, _ = match_part(flipped.as_quat(), label)
    assert angle == pytest.approx(0.0, abs=1e-7)
    assert np.allclose(point, POSE_R.apply([ROD, 0, 0]) + POSE_T)  # the other end
    plain = PartLabel(Q_LABEL.as_quat(), POSE_T, POSE_T, POSE_R.as_quat(), None)
    assert math.degrees(match_part(flipped.as_quat(), plain)[0]) == pytest.approx(180.0, abs=1e-6)
    # 181 degrees one way is 179 the other: the error never exceeds 180
    for deg, expected in [(179.0, 179.0), (181.0, 179.0), (359.0, 1.0)]:
        pred = Q_LABEL * rot([0.2, 1.0, 0.0], deg)
        assert math.degrees(match_part(pred.as_quat(), plain)[0]) == pytest.approx(
            expected, abs=1e-6
        )
    # 179 degrees from the label about the flip's axis is 1 degree from the flipped label
    near_flip = Q_LABEL * (POSE_R * rot([0, 0, 1], 179) * POSE_R.inv()).inv()
    assert math.degrees(match_part(near_flip.as_quat(), label)[0]) == pytest.approx(1.0, abs=1e-6)


def test_cylinder_axis_closed_form_matches_a_fine_search():
    sym = Symmetry.parse(CYLINDER_SYM)
    label = PartLabel(Q_LABEL.as_quat(), POSE_T, POSE_T, POSE_R.as_quat(), sym)
    axis_cam = POSE_R.apply([0.0, 0.0, 1.0])
    # a twist about the camera-frame axis is free; a tilt off it is not
    assert match_part((Q_LABEL * rot(axis_cam, 40).inv()).as_quat(), label)[0] == pytest.approx(
        0, abs=1e-7
    )
    tilt = np.cross(axis_cam, [1.0, 0.0, 0.0])
    err = math.degrees(match_part((Q_LABEL * rot(tilt, 25)).as_quat(), label)[0])
    assert err == pytest.approx(25.0, abs=1e-6)
    fine, _ = part_equivalents(
        Q_LABEL.as_quat(), POSE_T, POSE_T, POSE_R.as_quat(), sym, axis_steps=7200
    )
    rng = np.random.default_rng(0)
    for pred in Rotation.random(20, random_state=rng):
        closed = match_part(pred.as_quat(), label)[0]
        search = (pred.inv() * Rotation.from_quat(fine)).magnitude().min()
        assert closed <= search + 1e-9 and search - closed < math.radians(0.03)


def test_box_takes_the_nearest_of_its_four_labels():
    sym = Symmetry.parse(BOX_SYM)
    label = PartLabel(Q_LABEL.as_quat(), POSE_T, POSE_T, POSE_R.as_quat(), sym)
    quats, _ = part_equivalents(Q_LABEL.as_quat(), POSE_T, POSE_T, POSE_R.as_quat(), sym)
    rng = np.random.default_rng(1)
    for pred in Rotation.random(20, random_state=rng):
        brute = (pred.inv() * Rotation.from_quat(quats)).magnitude().min()
        assert match_part(pred.as_quat(), label)[0] == pytest.approx(brute, abs=1e-9)
    for q in quats:
        assert match_part(q, label)[0] == pytest.approx(0.0, abs=1e-7)


def test_a_tool_turn_is_taken_jointly_for_both_parts():
    tool_r = rot([0.0, 1.0, 1.0], 30)
    tool_sym = Symmetry.parse({"center": [0.0, 0.0, 0.0], "axis": None, "turns": [HALF_X]})
    g = Rotation.from_quat(tool_turns(tool_r.as_quat(), tool_sym)[1])
    assert g.magnitude() == pytest.approx(math.pi)
    q_i, q_j = rot([1, 0, 0], 20), rot([0, 1, 0], -35)
    labels = [PartLabel(q.as_quat(), POSE_T, POSE_T, POSE_R.as_quat(), None) for q in (q_i, q_j)]
    both = match_pair(
        np.stack([(g * q_i).as_quat(), (g * q_j).as_quat()]), labels, tool_r.as_quat(), tool_sym
    )
    assert np.allclose(both.rot_deg, 0.0, atol=1e-6)
    # one part turned, the other not: no single tool turn explains both
    one = match_pair(
        np.stack([(g * q_i).as_quat(), q_j.as_quat()]), labels, tool_r.as_quat(), tool_sym
    )
    assert sorted(np.round(one.rot_deg, 6)) == [0.0, 180.0]


def test_malformed_symmetry_is_a_clear_error():
    with pytest.raises(SymmetryError, match="schema 2"):
        Symmetry.parse({"type": "axial", "axis": [1, 0, 0]})
    with pytest.raises(SymmetryError, match="axis"):
        Symmetry.parse({"center": [0, 0, 0], "axis": [0, 0, 0], "turns": []})
    assert Symmetry.parse(None) is None


def test_losses_take_the_nearest_equivalent_jointly():
    """The geometry losses are zero on any equivalent label (a part's own turn, the tool's turn
    for both parts at once) and not on a mix the symmetries do not allow."""
    sym = Symmetry.parse(BOX_SYM)
    q_parts = [rot([1, 0, 0], 20), rot([0, 1, 0], -35)]
    eq = [part_equivalents(q.as_quat(), POSE_T, POSE_T, POSE_R.as_quat(), sym) for q in q_parts]
    equiv_q = torch.tensor(np.stack([e[0] for e in eq]), dtype=torch.float64)[None]  # (1,2,4,4)
    equiv_uv = torch.tensor([[[10.0, 20.0]] * 4, [[30.0, 40.0]] * 4], dtype=torch.float64)[None]
    equiv_uv[0, 0, 2] = torch.tensor([14.0, 20.0])  # a turn that moves part i's attach point
    valid = torch.ones((1, 2, 4), dtype=torch.bool)
    g = Rotation.from_quat(HALF_Y)
    turns = torch.tensor([[0.0, 0.0, 0.0, 1.0], HALF_Y], dtype=torch.float64)[None]
    turns_valid = torch.ones((1, 2), dtype=torch.bool)
    scale = torch.full((1, 2, 2), 10.0, dtype=torch.float64)

    def losses(q_i, q_j, uv):
        q = torch.tensor(np.stack([q_i.as_quat(), q_j.as_quat()]), dtype=torch.float64)[None]
        uv = torch.tensor(uv, dtype=torch.float64)[None]
        a, b = geometry_losses(uv, scale, q, equiv_uv, equiv_q, valid, turns, turns_valid)
        return float(a), float(b)

    turned_i = Rotation.from_quat(eq[0][0][2])
    assert losses(turned_i, q_parts[1], [[14.0, 20.0], [30.0, 40.0]]) == pytest.approx((0, 0))
    # the attach point goes with the rotation: the other equivalent's point costs
    assert losses(turned_i, q_parts[1], [[10.0, 20.0], [30.0, 40.0]])[0] > 0.05
    tool_turned = (g * q_parts[0], g * q_parts[1])
    assert losses(*tool_turned, [[10.0, 20.0], [30.0, 40.0]]) == pytest.approx((0, 0), abs=1e-9)
    assert losses(tool_turned[0], q_parts[1], [[10.0, 20.0], [30.0, 40.0]])[1] > 0.05


def test_a_tool_axis_twist_shared_by_both_parts_is_forgiven():
    tool_r = rot([1.0, 0.0, 1.0], 40)
    tool_sym = Symmetry.parse({"center": [0.0, 0.0, 0.0], "axis": [1.0, 0.0, 0.0], "turns": []})
    twist = rot(tool_r.apply([1.0, 0.0, 0.0]), 37.3)  # about the tool's axis, camera frame
    q_i, q_j = rot([1, 0, 0], 20), rot([0, 1, 0], -35)
    labels = [PartLabel(q.as_quat(), POSE_T, POSE_T, POSE_R.as_quat(), None) for q in (q_i, q_j)]
    pred = np.stack([(twist * q_i).as_quat(), (twist * q_j).as_quat()])
    match = match_pair(pred, labels, tool_r.as_quat(), tool_sym)
    assert (match.rot_deg < 0.25).all()  # the axis is sampled every 0.5 degrees
    assert not np.allclose(match.rot_deg, 0.0, atol=1e-6)  # 37.3 lies between two samples
    bare = match_pair(pred, labels, tool_r.as_quat(), None)
    assert np.allclose(bare.rot_deg, 37.3, atol=1e-6)
