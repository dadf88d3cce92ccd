"""The labels of generated samples: the contract of DESIGN.md's "Construction and labels"."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tcgen import GeneratorConfig
from tcgen.framing import IMAGE_MARGIN, closest_distance
from tcgen.generate import generate_scene
from tcgen.geometry import apply, invert
from tcgen.sensing import intrinsics, look_at, random_view
from tcgen.tools.base import to_arrays

CONFIG = GeneratorConfig(resolution=(320, 240))
SEEDS = [(3, i) for i in range(8)]


@pytest.fixture(scope="module")
def scenes():
    return [generate_scene(CONFIG, seed, index) for seed, index in SEEDS]


def test_exactly_one_target_that_is_the_argmax_with_margin(scenes):
    for scene in scenes:
        pairs = scene.sample.pairs
        targets = [p for p in pairs if p.target]
        assert len(targets) == 1
        runner_up = max(p.fitness for p in pairs if not p.target) if len(pairs) > 1 else 0.0
        assert targets[0].fitness - runner_up >= CONFIG.margin
        assert targets[0].fitness >= CONFIG.min_fitness  # a perfect build passes IoU >= 0.5
        assert targets[0].fitness == max(p.fitness for p in pairs)


def test_pairs_cover_every_i_lt_j_and_only_constructions_score(scenes):
    for scene in scenes:
        n = len(scene.sample.parts)
        assert [p.parts for p in scene.sample.pairs] == [
            [i, j] for i in range(n) for j in range(i + 1, n)
        ]
        for p in scene.sample.pairs:
            construction = scene.table.construction_of(*p.parts)
            if construction is None:
                assert p.fitness == 0.0
                assert p.attach_xyz is None and p.quaternions is None and p.attach_uv is None
            else:
                assert 0.0 < p.fitness <= 1.0
                assert p.attach_xyz is not None and p.quaternions is not None


def test_pair_lookup_in_either_order_and_a_missing_pair_named(scenes):
    sample = scenes[0].sample
    assert sample.pair(1, 0) is sample.pair(0, 1)
    with pytest.raises(KeyError, match="no pair of parts 0 and 99"):
        sample.pair(0, 99)  # a KeyError, not a StopIteration that ends a caller's loop


def test_target_rotation_puts_part_vertices_where_the_tool_has_them(scenes):
    """q applied to a part on the table gives the pose its role has in the tool scene."""
    for scene in scenes:
        sample = scene.sample
        cam_world = invert(scene.camera_world)
        tool_cam = cam_world @ scene.tool_world
        for p in sample.pairs:
            if p.fitness <= 0:
                continue
            joint = scene.table.joints[scene.table.construction_of(*p.parts)]
            attach_tool_cam = apply(tool_cam, joint[None])[0]
            for k, q, attach in zip(p.parts, p.quaternions, p.attach_xyz, strict=True):
                local, _ = to_arrays(scene.table.candidates[k].solid)
                on_table = apply(cam_world @ scene.parts_world[k], local)
                rotated = (on_table - attach) @ Rotation.from_quat(q).as_matrix().T
                in_tool = apply(tool_cam, local + joint)
                np.testing.assert_allclose(rotated + attach_tool_cam, in_tool, atol=1e-6)
                assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12


def test_attach_pixels_are_projections_of_attach_points(scenes):
    for scene in scenes:
        sample = scene.sample
        K = np.asarray(sample.camera.K).reshape(3, 3)
        points = [(sample.tool.attach_xyz, sample.tool.attach_uv)]
        for p in sample.pairs:
            if p.attach_xyz:
                points += list(zip(p.attach_xyz, p.attach_uv, strict=True))
        for xyz, uv in points:
            x, y, z = xyz
            np.testing.assert_allclose(
                uv, [K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]], atol=1e-9
            )


def test_boxes_equal_mask_extents(scenes):
    for scene in scenes:
        s = scene.sample
        objects = [(s.tool, s.tool_mask)] + [(p, s.parts_mask) for p in s.parts]
        for label, mask in objects:
            ys, xs = np.nonzero(mask == label.mask_id)
            assert label.box == [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]


def test_attach_points_of_the_target_lie_on_its_parts(scenes):
    """A cut part's origin is its attach point; in the camera it is the part pose's position."""
    for scene in scenes:
        s = scene.sample
        for k, xyz in zip(s.target.parts, s.target.attach_xyz, strict=True):
            np.testing.assert_allclose(xyz, s.parts[k].pose.position, atol=1e-12)


def test_visible_fractions_and_depth(scenes):
    for scene in scenes:
        s = scene.sample
        assert 0.5 <= s.tool.visible_fraction <= 1.0
        for k in s.target.parts:
            assert 0.5 <= s.parts[k].visible_fraction <= 1.0
        assert s.tool_depth.dtype == np.uint16 and s.tool_depth.shape == (240, 320)
        assert s.parts_mask.dtype == np.uint8
        assert set(np.unique(s.parts_mask)) == {0, *range(1, len(s.parts) + 1)}
        # every object is deeper than the sensor reads from (kinect_v1: 0.4 m), the table
        # about half a metre away (tcgen.framing)
        objects = s.parts_depth[(s.parts_depth > 0) & (s.parts_mask > 0)]
        assert objects.min() >= 1000 * s.framing["near_depth"] - 10  # minus the noise
        assert 400 < np.median(s.parts_depth[s.parts_depth > 0]) < 900


def test_candidate_order_says_nothing(scenes):
    positions = [tuple(s.sample.target.parts) for s in scenes]
    assert len(set(positions)) > 1


def _digest(seed: int, index: int) -> str:
    code = (
        "import hashlib, json, sys; from tcgen import GeneratorConfig; "
        "from tcgen.generate import generate_sample; "
        f"s = generate_sample(GeneratorConfig(resolution=(320, 240)), {seed}, {index}); "
        "h = hashlib.sha256(json.dumps(s.labels()).encode()); "
        "[h.update(a.tobytes()) for a in s.images().values()]; print(h.hexdigest())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_same_seed_and_index_give_the_same_bytes_in_two_processes(scenes):
    seed, index = SEEDS[1]
    first, second = _digest(seed, index), _digest(seed, index)
    assert first == second
    s = scenes[1].sample
    h = hashlib.sha256(json.dumps(s.labels()).encode())
    for a in s.images().values():
        h.update(a.tobytes())
    assert h.hexdigest() == first


def test_the_camera_frames_the_objects_as_close_as_it_may():
    """At the fitted distance every point is in the image and deep enough; a little closer,
    one is not (the fit is tight, not just safe)."""
    rng = np.random.default_rng(3)
    points = np.concatenate([rng.uniform(-0.15, 0.15, (200, 2)), rng.uniform(0, 0.04, (200, 1))], 1)
    config = GeneratorConfig(resolution=(320, 240))
    K = intrinsics(config)
    target, direction, roll = random_view(rng, np.zeros(2))
    axes = look_at(target + direction, target, roll)[:3, :3]
    d = closest_distance(points, target, axes, K, config.size, config.near_depth)

    def seen(distance: float) -> bool:
        cam = (points - (target + distance * direction)) @ axes
        u = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]
        v = K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
        m = IMAGE_MARGIN
        inside = (u >= m - 1e-9) & (u <= 319 - m + 1e-9) & (v >= m - 1e-9) & (v <= 239 - m + 1e-9)
        return bool(inside.all() and cam[:, 2].min() >= config.near_depth - 1e-9)

    assert seen(d) and seen(1.3 * d) and not seen(0.98 * d)
