"""Each metric on hand-made predictions whose answers are known."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tcmodel.metrics import (
    Prediction,
    average_precision,
    breakdown,
    match_boxes,
    rotation_error_deg,
    score_sample,
    sign_aligned_abs_error,
    summarise,
)
from tcmodel.synthetic import make_sample


def quat_z(deg):
    a = math.radians(deg)
    return [0.0, 0.0, math.sin(a / 2), math.cos(a / 2)]


def perfect(sample, score=0.95):
    """A prediction that is the sample's labels, the target pair scored `score`."""
    boxes = np.array([p.box for p in sample.parts], dtype=float)
    n = len(boxes)
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    target = sample.target
    k_t = next(k for k, (i, j) in enumerate(pairs) if [i, j] == target.parts)
    scores = np.full(len(pairs), (1 - score) / max(1, len(pairs) - 1))
    scores[k_t] = score
    uv = np.zeros((len(pairs), 2, 2))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(pairs), 2, 1))
    uv[k_t] = target.attach_uv
    q[k_t] = target.quaternions
    return Prediction(
        tool_box=np.array(sample.tool.box, dtype=float),
        tool_score=1.0,
        part_boxes=boxes,
        part_scores=np.ones(n),
        pairs=pairs,
        scores=scores,
        attach_uv=uv,
        quaternions=q,
    ), k_t


@pytest.fixture
def sample():
    return make_sample(7, 3)


def test_perfect_prediction_scores_perfectly(sample):
    pred, _ = perfect(sample)
    s = score_sample(pred, sample)
    assert s.correct and s.ape_abs == 0 and s.ape_euclid == 0 and s.rqe == 0
    assert s.rot_deg == pytest.approx(0, abs=1e-4)
    assert s.target_found and s.tool_found
    report = summarise([s])
    assert report["ats"] == 1 and report["box_ap50"] == pytest.approx(1.0)
    assert report["ats_t"] == {"0.5": 1.0, "0.7": 1.0, "0.9": 1.0}


def test_wrong_pair_is_not_a_top_selection(sample):
    pred, k_t = perfect(sample)
    other = (k_t + 1) % len(pred.scores)
    pred.scores[[k_t, other]] = pred.scores[[other, k_t]]
    s = score_sample(pred, sample)
    assert not s.correct
    assert s.ape_abs == 0  # the target pair's geometry is still scored, wherever it ranks


def test_score_under_the_threshold_counts_for_ats_only(sample):
    pred, _ = perfect(sample, score=0.6)
    report = summarise([score_sample(pred, sample)])
    assert report["ats"] == 1.0
    assert report["ats_t"] == {"0.5": 1.0, "0.7": 0.0, "0.9": 0.0}


def test_breakdown_scores_each_group_on_its_own_samples(sample):
    right, k_t = perfect(sample)
    wrong, _ = perfect(sample)
    other = (k_t + 1) % len(wrong.scores)
    wrong.scores[[k_t, other]] = wrong.scores[[other, k_t]]
    scores = [score_sample(p, sample) for p in (right, wrong, right)]
    groups = breakdown(scores, ["hammer", "axe", "hammer"])
    assert list(groups) == ["axe", "hammer"]
    assert groups["hammer"]["samples"] == 2 and groups["hammer"]["ats"] == 1.0
    assert groups["axe"]["samples"] == 1 and groups["axe"]["ats"] == 0.0
    assert set(groups["axe"]) == {"samples", "ats", "ape_px", "rot_deg"}


def test_boxes_must_overlap_by_half_to_count(sample):
    pred, _ = perfect(sample)
    t = sample.target.parts[0]
    box = pred.part_boxes[t]
    w = box[2] - box[0]
    pred.part_boxes[t] = box + np.array([0.6 * w, 0, 0.6 * w, 0])  # IoU 0.25
    s = score_sample(pred, sample)
    assert not s.correct and not s.target_found and s.tool_found


def test_match_boxes_is_one_to_one_at_iou_half():
    gt = np.array([[0, 0, 10, 10], [20, 0, 30, 10]], dtype=float)
    pred = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 0, 26, 10]], dtype=float)
    assert match_boxes(pred, gt).tolist() == [0, -1, 1]  # 2nd duplicates the 1st; 3rd IoU 0.6


def test_attach_point_errors_in_pixels(sample):
    pred, k_t = perfect(sample)
    pred.attach_uv[k_t] = np.asarray(sample.target.attach_uv) + np.array([[3.0, 4.0], [0.0, 0.0]])
    s = score_sample(pred, sample)
    assert s.ape_abs == pytest.approx((3 + 4) / 4)  # mean over the four coordinates
    assert s.ape_euclid == pytest.approx((5 + 0) / 2)  # mean over the two points


def test_q_and_minus_q_are_the_same_rotation():
    q = np.array(quat_z(40.0))
    assert sign_aligned_abs_error(-q, q) == 0
    assert rotation_error_deg(-q, q) == pytest.approx(0, abs=1e-6)
    assert rotation_error_deg(quat_z(30.0), quat_z(-20.0)) == pytest.approx(50.0)
    assert sign_aligned_abs_error(quat_z(30.0), quat_z(30.0)) == 0


def test_symmetric_part_forgives_turns_about_its_axis():
    axial = {"center": [0.0, 0.0, 0.0], "axis": [1.0, 0.0, 0.0], "turns": []}
    on_table = [0.0, 0.0, 0.0, 1.0]  # part frame = camera frame, axis along camera x
    about_axis = [math.sin(math.radians(35)), 0.0, 0.0, math.cos(math.radians(35))]  # 70 deg
    gt = [0.0, 0.0, 0.0, 1.0]
    assert rotation_error_deg(about_axis, gt) == pytest.approx(70.0)
    assert rotation_error_deg(about_axis, gt, on_table, axial) == pytest.approx(0.0, abs=1e-5)
    # a turn about another axis still counts in full
    assert rotation_error_deg(quat_z(30), gt, on_table, axial) == pytest.approx(30.0)
    # the axis is in the part's frame: lying turned by 90 deg about z, it points along camera y
    turned = quat_z(90)
    about_y = [0.0, math.sin(math.radians(25)), 0.0, math.cos(math.radians(25))]
    assert rotation_error_deg(about_y, gt, turned, axial) == pytest.approx(0.0, abs=1e-5)
    assert rotation_error_deg(about_y, gt, on_table, axial) == pytest.approx(50.0)


def turned_about_z(q, deg):
    """q followed by a turn of `deg` about the camera's z axis."""
    a = math.radians(deg)
    return (Rotation.from_rotvec([0.0, 0.0, a]) * Rotation.from_quat(q)).as_quat()


def test_rotation_median_and_accuracy_count_target_parts(sample):
    """rot_deg_median and rot_acc_30 are over the target parts (two per sample); rot_deg stays
    the mean over samples of the two parts' mean."""
    scores = []
    for errors in ([20.0, 50.0], [5.0, 70.0]):  # a block's half turn is 110 from 70
        pred, k_t = perfect(sample)
        for m in range(2):
            pred.quaternions[k_t, m] = turned_about_z(pred.quaternions[k_t, m], errors[m])
        scores.append(score_sample(pred, sample))
        assert scores[-1].rot_parts == pytest.approx(errors, abs=1e-6)
    report = summarise(scores)
    assert report["rot_deg"] == pytest.approx((35.0 + 37.5) / 2, abs=1e-6)
    assert report["rot_deg_median"] == pytest.approx(35.0, abs=1e-6)
    assert report["rot_acc_30"] == pytest.approx(0.5)


def test_a_part_turned_onto_itself_is_no_error(sample):
    """A block's half turn about its vertical axis builds the same tool: its attach point is then
    at the block's other end, and APE and rot_deg are nought; the paper's RQE is not."""
    pred, k_t = perfect(sample)
    target = sample.target
    m = 0
    part = next(p for p in sample.parts if p.index == target.parts[m])
    centre = np.asarray(part.pose.position)
    point = np.asarray(target.attach_xyz[m])
    other_end = np.array([2 * centre[0] - point[0], 2 * centre[1] - point[1], point[2]])
    pred.attach_uv[k_t, m] = sample.camera.project(other_end[None])[0]
    flip = Rotation.from_quat(part.pose.orientation) * Rotation.from_quat([0, 0, 1, 0])
    flip = flip * Rotation.from_quat(part.pose.orientation).inv()
    pred.quaternions[k_t, m] = (Rotation.from_quat(target.quaternions[m]) * flip.inv()).as_quat()
    s = score_sample(pred, sample)
    assert s.ape_abs == pytest.approx(0.0, abs=1e-6) and s.rot_deg == pytest.approx(0, abs=1e-5)
    assert s.rqe > 0.1
    # without the symmetry label the same prediction is half a turn and a part's length off
    bare = dataclasses.replace(
        sample, parts=[dataclasses.replace(p, symmetry=None) for p in sample.parts]
    )
    s = score_sample(pred, bare)
    assert s.rot_parts[m] == pytest.approx(180.0, abs=1e-5) and s.ape_abs > 3


def test_rotation_errors_after_sign_alignment(sample):
    pred, k_t = perfect(sample)
    pred.quaternions[k_t] = -pred.quaternions[k_t]
    s = score_sample(pred, sample)
    assert s.rqe == pytest.approx(0, abs=1e-9) and s.rot_deg == pytest.approx(0, abs=1e-4)


def test_average_precision():
    assert average_precision([(0.9, True), (0.8, True)], 2) == pytest.approx(1.0)
    # a false positive ranked first: precision 1/2 at recall 1/2, 2/3 at recall 1; interpolated
    # (the best precision at this recall or more) that is 2/3 all along
    assert average_precision([(0.9, False), (0.8, True), (0.7, True)], 2) == pytest.approx(2 / 3)
    assert average_precision([(0.9, True), (0.8, False), (0.7, True)], 2) == pytest.approx(
        0.5 * 1.0 + 0.5 * (2 / 3)
    )
    assert average_precision([(0.9, True)], 2) == pytest.approx(0.5)  # half the parts missed
    assert average_precision([], 3) == 0.0
