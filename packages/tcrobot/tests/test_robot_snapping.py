"""Snapping: rotations a few degrees off end with the rectangles parallel or perpendicular."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tcrobot import PerceptionError, Prediction, make_plan, oracle
from tcrobot.snapping import MIN_SHARPNESS, snap, snap_error, yaw

SHARP = [2.0, 2.0]


def _axis(deg: float) -> np.ndarray:
    return np.array([np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))])


def _heading_deg(R: np.ndarray, axis: np.ndarray) -> float:
    v = R @ np.array([*axis, 0.0])
    return float(np.degrees(np.arctan2(v[1], v[0])))


@pytest.mark.parametrize("second_turn", [-20.0, 70.0, 160.0])  # parallel, perpendicular, parallel
@pytest.mark.parametrize(("off0", "off1"), [(3.0, -1.5), (-3.0, 1.0), (0.0, 4.5)])
def test_a_few_degrees_off_snap_back(second_turn, off0, off1):
    axes = [_axis(20.0), _axis(70.0)]
    truth = [yaw(np.deg2rad(30.0)), yaw(np.deg2rad(second_turn))]
    assert abs(snap_error(truth, axes)) < 1e-9
    predicted = [yaw(np.deg2rad(off0)) @ truth[0], yaw(np.deg2rad(off1)) @ truth[1]]
    snapped, corrections = snap(predicted, axes, SHARP)
    assert abs(snap_error(snapped, axes)) < 1e-9
    # the even split keeps the mean of the errors: each part ends that far from the truth
    common = (off0 + off1) / 2
    for R, T, axis in zip(snapped, truth, axes, strict=True):
        assert _heading_deg(R, axis) - _heading_deg(T, axis) == pytest.approx(common, abs=1e-6)
    assert np.degrees(corrections[0] - corrections[1]) == pytest.approx(off1 - off0, abs=1e-6)


def test_snapping_keeps_the_tilt():
    """A part that must roll onto another face keeps that roll; only its yaw changes."""
    axes = [_axis(0.0), _axis(90.0)]
    roll = Rotation.from_rotvec([np.pi / 2, 0, 0]).as_matrix()
    flip = Rotation.from_rotvec([0, np.pi, 0]).as_matrix()
    predicted = [yaw(np.deg2rad(3.0)) @ roll, yaw(np.deg2rad(-2.0)) @ flip]
    snapped, _ = snap(predicted, axes, SHARP)
    for R, P in zip(snapped, predicted, strict=True):
        turn = R @ P.T
        assert np.allclose(turn[:, 2], [0, 0, 1]) and np.allclose(turn[2], [0, 0, 1])
        assert R[2, 2] == pytest.approx(P[2, 2])
    assert abs(snap_error(snapped, axes)) < 1e-9


def test_no_snap_for_a_disc_or_a_configuration_far_from_square():
    axes = [_axis(0.0), _axis(0.0)]
    predicted = [yaw(np.deg2rad(3.0)), np.eye(3)]
    _, corrections = snap(predicted, axes, [MIN_SHARPNESS - 0.01, 2.0])
    assert corrections == [0.0, 0.0]
    _, corrections = snap([yaw(np.deg2rad(20.0)), np.eye(3)], axes, SHARP)
    assert corrections == [0.0, 0.0]
    _, corrections = snap(predicted, axes, SHARP, tolerance=0.0)
    assert corrections == [0.0, 0.0]


def test_planner_undoes_a_few_degrees_on_real_samples(scenes):
    """Samples whose target rectangles are parallel or perpendicular (within a degree):
    labels turned by +2 and -2 degrees about the vertical plan to corrections of -2 and +2."""
    checked = 0
    for scene in scenes:
        s = scene.sample
        right = oracle(s)
        try:
            exact = make_plan(right, s.parts_depth, s.camera)
        except PerceptionError:  # a part the depth does not show: nothing to snap
            continue
        if any(p.rectangle.sharpness < MIN_SHARPNESS for p in exact.parts):
            continue
        to_table = exact.world_from_table[:3, :3]
        labelled = [to_table.T @ p.predicted_rotation @ to_table for p in exact.parts]
        if abs(snap_error(labelled, [p.rectangle.axis for p in exact.parts])) > np.deg2rad(1.0):
            continue
        up = s.camera.world_from_camera[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        slot = {k: i for i, k in enumerate(right.pair)}
        offsets = {exact.parts[0].index: 2.0, exact.parts[1].index: -2.0}
        q = [
            Rotation.from_rotvec(up * np.deg2rad(offsets[k]))
            * Rotation.from_quat(right.quaternions[slot[k]])
            for k in right.pair
        ]
        turned = Prediction(
            right.boxes,
            right.pair,
            right.score,
            right.attach_uv,
            [r.as_quat() for r in q],
            right.attach_xyz,
        )
        plan = make_plan(turned, s.parts_depth, s.camera)
        for p in plan.parts:
            assert np.degrees(p.yaw_correction) == pytest.approx(-offsets[p.index], abs=0.6)
        checked += 1
    assert checked >= 3
