"""Simulated construction: the oracle builds the tool, and wrong plans do not.

The oracle check is the test that the labels, their frames and the planner agree: the sample's
own pair, attach points and rotations, through the planner and the simulated gripper, must
rebuild the reference tool. A perfect build of the target scores exactly its labelled fitness,
and tcgen's labels put about one target in ten below DESIGN.md's 0.5 (both parts drawn small),
so the rate is taken over the targets that can pass at all, and the fitness itself is checked
against the built IoU on every sample.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation
from tcrobot import Prediction, make_plan, oracle
from tcrobot.draw_build import CAPTION, PANEL, draw_build
from tcrobot.sim import SUCCESS_IOU, attach_images, built_and_reference, built_iou, execute


def test_oracle_rebuilds_the_reference_tool(scenes, oracle_outcomes):
    buildable = [
        (scene, out)
        for scene, out in zip(scenes, oracle_outcomes, strict=True)
        if scene.sample.target.fitness >= SUCCESS_IOU
    ]
    assert len(buildable) >= 40
    assert {len(scene.sample.parts) for scene, _ in buildable} == {3, 4, 5, 6}
    failures = [
        (scene.sample.scene_index, out.reason) for scene, out in buildable if not out.success
    ]
    assert len(failures) <= 0.05 * len(buildable), failures


def test_oracle_build_scores_the_labelled_fitness(scenes, oracle_outcomes):
    """Where the plan ran, the built tool's IoU is the pair's fitness: labels and sim agree.

    The plan is perceived from noisy depth, so a few builds land a few points of IoU short: on
    200 held-out samples 94 % are within 0.05 (92 % with tcgen 0.1's farther camera)."""
    ran = [out for out in oracle_outcomes if out.iou > 0]
    assert len(ran) >= 0.95 * len(scenes)
    close = [abs(out.iou - out.fitness) <= 0.05 for out in ran]
    assert sum(close) >= 0.9 * len(ran)


def test_labelled_placement_gives_exactly_the_fitness(scenes):
    """Parts moved by their labels alone (no perception): IoU equals fitness to 1e-9."""
    for scene in scenes[:8]:
        s = scene.sample
        target = s.target
        R_wc = s.camera.world_from_camera
        meet = np.array([0.3, -0.3, 0.05])
        finals = []
        for k, q, a in zip(target.parts, target.quaternions, target.attach_xyz, strict=True):
            R = R_wc[:3, :3] @ Rotation.from_quat(q).as_matrix() @ R_wc[:3, :3].T
            motion = np.eye(4)
            motion[:3, :3] = R
            motion[:3, 3] = meet - R @ (R_wc[:3, :3] @ a + R_wc[:3, 3])
            finals.append(motion @ scene.parts_world[k])
        iou = built_iou(scene, tuple(target.parts), finals, meet)
        assert abs(iou - target.fitness) < 1e-9


def test_a_model_s_boxes_in_another_order_build_the_same(scenes, oracle_outcomes):
    """A model's plan indexes its own detections, which come in its own order: the simulator
    builds with the parts under the grasps, so the order of the boxes changes nothing."""
    tried = 0
    for scene, out in zip(scenes, oracle_outcomes, strict=True):
        if not out.success or tried == 8:
            continue
        s = scene.sample
        right = oracle(s)
        order = np.roll(np.arange(len(right.boxes)), 1)  # box k of the model is part order[k]
        where = {int(part): k for k, part in enumerate(order)}
        shuffled = Prediction(
            right.boxes[order],
            (where[right.pair[0]], where[right.pair[1]]),
            right.score,
            right.attach_uv,
            right.quaternions,
            right.attach_xyz,
        )
        outcome = execute(scene, make_plan(shuffled, s.parts_depth, s.camera))
        assert sorted(outcome.built) == sorted(right.pair) and outcome.success
        assert outcome.iou == out.iou
        tried += 1
    assert tried == 8


def end_for_end(sample, right: Prediction, m: int) -> Prediction | None:
    """The oracle's prediction with its part m turned by the first of the part's symmetries that
    carries its attach point more than 2 cm away (a rod end for end): another label that builds
    the same tool. None when the part has no such turn."""
    part = sample.parts[right.pair[m]]
    symmetry = part.symmetry
    if symmetry is None or not symmetry["turns"]:
        return None
    centre = np.asarray(symmetry["center"])
    for q in symmetry["turns"]:
        turn = Rotation.from_quat(q)
        a = turn.apply(-centre) + centre  # where the attach point (the origin) goes
        if np.linalg.norm(a) > 0.02:
            break
    else:
        return None
    R = Rotation.from_quat(part.pose.orientation)
    point = R.apply(a) + np.asarray(part.pose.position)
    quaternions, xyz, uv = right.quaternions.copy(), right.attach_xyz.copy(), right.attach_uv.copy()
    quaternions[m] = (Rotation.from_quat(quaternions[m]) * R * turn.inv() * R.inv()).as_quat()
    xyz[m], uv[m] = point, sample.camera.project(point[None])[0]
    return Prediction(right.boxes, right.pair, right.score, uv, quaternions, xyz)


def test_a_symmetric_part_placed_end_for_end_builds_the_same(scenes, oracle_outcomes):
    """A part that its symmetry maps onto itself end for end has its cut face at either end: a
    plan that attaches the other end builds the same tool, and must pass as the oracle's does
    (the built tool's joint is taken at the image of the attach point the plan meant)."""
    tried = []
    for scene, out in zip(scenes, oracle_outcomes, strict=True):
        s = scene.sample
        if not out.success:
            continue
        for m in (0, 1):
            turned = end_for_end(s, oracle(s), m)
            if turned is None:
                continue
            outcome = execute(scene, make_plan(turned, s.parts_depth, s.camera))
            tried.append((s.scene_index, outcome.success, round(outcome.iou - out.iou, 3)))
    assert len(tried) >= 5, tried
    assert sum(ok for _, ok, _ in tried) >= 0.9 * len(tried), tried
    assert all(abs(change) <= 0.1 for _, _, change in tried), tried


def test_attach_images_of_a_rod_are_its_two_ends():
    """A rod 0.2 m long along x with its attach point at one end (the origin): a half turn about
    its middle carries the point to the other end, and its axis of revolution keeps it there."""
    symmetry = {"center": [0.1, 0.0, 0.0], "axis": [1.0, 0.0, 0.0], "turns": [[0, 0, 1, 0]]}
    images = attach_images(symmetry)
    assert np.allclose(images[0], 0.0)
    ends = np.unique(np.round(images, 9), axis=0)
    assert np.allclose(ends, [[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]])
    assert np.allclose(attach_images(None), [[0.0, 0.0, 0.0]])


def test_a_wrong_pair_fails(scenes):
    """Two parts that are no construction, given the target's rotations, build no tool."""
    tried = 0
    for scene in scenes:
        s = scene.sample
        others = [k for k in range(len(s.parts)) if k not in s.target.parts]
        if len(others) < 2 or s.pair(*others[:2]).fitness > 0:
            continue
        right = oracle(s)
        centres = right.boxes[others[:2]].reshape(2, 2, 2).mean(axis=1)
        wrong = Prediction(right.boxes, tuple(others[:2]), 0.9, centres, right.quaternions)
        outcome = execute(scene, make_plan(wrong, s.parts_depth, s.camera))
        assert not outcome.success and outcome.iou < SUCCESS_IOU
        tried += 1
    assert tried >= 10


def turned_a_quarter(sample, right: Prediction) -> Prediction:
    """The prediction with both rotations turned 90 degrees about the vertical."""
    up = sample.camera.world_from_camera[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    turned_q = (
        Rotation.from_rotvec(up * np.pi / 2) * Rotation.from_quat(right.quaternions)
    ).as_quat()
    return Prediction(
        right.boxes, right.pair, right.score, right.attach_uv, turned_q, right.attach_xyz
    )


def test_the_right_pair_turned_a_quarter_fails(scenes, oracle_outcomes):
    """The target pair with both rotations turned 90 degrees about the vertical: snapping
    keeps parallel and perpendicular, so it cannot undo that, and the tool comes out wrong."""
    tried = 0
    for scene, out in zip(scenes, oracle_outcomes, strict=True):
        if not out.success or tried == 12:
            continue
        s = scene.sample
        turned = turned_a_quarter(s, oracle(s))
        outcome = execute(scene, make_plan(turned, s.parts_depth, s.camera))
        assert not outcome.success and outcome.iou < SUCCESS_IOU
        tried += 1
    assert tried == 12


def test_strict_mode_fails_on_a_grasp_that_lands_on_the_part(scenes):
    """A grasp opened narrower than the part: the pads land on it; strict mode fails it."""
    scene = scenes[0]
    s = scene.sample
    plan = make_plan(oracle(s), s.parts_depth, s.camera)
    plan.parts[0].grasp.width = 0.3 * plan.parts[0].grasp.part_width
    assert execute(scene, plan).problems
    strict = execute(scene, plan, strict=True)
    assert not strict.success and "finger pad" in strict.reason


def _silhouette_iou(picture: np.ndarray) -> float:
    """Overlap seen from above in a build picture: the left panel's reference (white) against
    the right panel's built parts (coloured; the reference's thin outline there is white)."""
    half = (picture.shape[1] - 4) // 2
    left, right = picture[:-CAPTION, :half], picture[:-CAPTION, -half:]
    reference = left.min(axis=2) > 200
    built = (right.max(axis=2) > 100) & (right.min(axis=2) < 150)
    return (reference & built).sum() / (reference | built).sum()


def test_build_picture_shows_a_good_build_on_its_reference_and_a_turned_one_off_it(
    scenes, oracle_outcomes
):
    """The picture draws the shapes the IoU compares: an oracle build covers its reference from
    above; the same parts turned a quarter about the vertical do not."""
    scene, out = next((s, o) for s, o in zip(scenes, oracle_outcomes, strict=True) if o.success)
    s = scene.sample
    right = oracle(s)
    plan = make_plan(right, s.parts_depth, s.camera)
    pair = (out.built[0], out.built[1])
    good = draw_build(
        *built_and_reference(scene, pair, out.placed_poses, plan.build_point), out.iou, None
    )
    turned = make_plan(turned_a_quarter(s, right), s.parts_depth, s.camera)
    bad_out = execute(scene, turned)
    bad_pair = (bad_out.built[0], bad_out.built[1])
    shapes = built_and_reference(scene, bad_pair, bad_out.placed_poses, turned.build_point)
    bad = draw_build(*shapes, bad_out.iou, bad_out.reason)
    assert good.shape == bad.shape == (PANEL + CAPTION, 2 * PANEL + 4, 3)
    assert _silhouette_iou(good) > 0.6 > _silhouette_iou(bad) + 0.2


def test_the_built_line_counts_constructions_and_draws_one_before_a_carried_build():
    """A build whose picked pair has no labelled fitness (a large right part carrying a wrong
    one past the IoU threshold) counts as built, not as filling the roles, and the picture
    shown is of a real construction even where the carried one scored the higher IoU."""
    from tcrobot.trials import built_line, summarise

    rows = [
        {
            "source": "run/last.pt",
            "parts": 3,
            "success": True,
            "iou": 0.77,
            "fitness": 0.0,
            "target_fitness": 0.9,
            "picture": "carried.png",
        },
        {
            "source": "run/last.pt",
            "parts": 4,
            "success": True,
            "iou": 0.74,
            "fitness": 0.8,
            "target_fitness": 0.9,
            "picture": "built.png",
        },
        {
            "source": "run/last.pt",
            "parts": 5,
            "success": False,
            "iou": 0.2,
            "fitness": 0.8,
            "target_fitness": 0.9,
            "picture": "failed.png",
        },
    ]
    line = built_line(summarise(rows, "run/last.pt"))
    assert "built 2 of 3 samples (66.7%; 1 with a pair that fills the two roles)" in line
    assert line.endswith("(IoU 0.74) beside its reference: built.png")
