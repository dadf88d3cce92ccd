"""The depth camera: the EGL renderer against pybullet's, and the noise models' statistics."""

from __future__ import annotations

import numpy as np
import pytest
from tcgen import GeneratorConfig
from tcgen.camera import Camera, Pose, depth_m
from tcgen.generate import generate_scene
from tcgen.geometry import apply, invert
from tcgen.sensing import intrinsics
from tcgen.sensing.noise import apply_noise, noise_parameters, to_millimetres
from tcgen.sensing.render import GLRenderer, Mesh, PybulletRenderer, background_meshes
from tcgen.tools.base import to_arrays


def test_egl_depth_agrees_with_pybullet_within_a_millimetre():
    config = GeneratorConfig(resolution=(320, 240), noise="none")
    scene = generate_scene(config, 1, 0)
    cam_world = invert(scene.camera_world)
    meshes = background_meshes(cam_world)
    for k, (c, T) in enumerate(zip(scene.table.candidates, scene.parts_world, strict=True)):
        vertices, faces = to_arrays(c.solid)
        meshes.append(Mesh(apply(cam_world @ T, vertices), faces, k + 1))
    K = intrinsics(config)
    gl = GLRenderer().render(meshes, K, 320, 240)
    pb = PybulletRenderer().render(meshes, K, 320, 240)
    both = (gl.depth > 0) & (pb.depth > 0)
    assert (gl.mask == pb.mask).mean() > 0.999
    assert np.abs(gl.depth - pb.depth)[both & (gl.mask == pb.mask)].max() < 1e-3
    for k in range(1, len(scene.table.candidates) + 1):
        assert gl.solo_pixels[k] == pytest.approx(pb.solo_pixels[k], rel=0.01)


def test_solo_pixels_count_each_covered_pixel_once():
    """A box seen alone covers exactly its projected rectangle, whatever faces are behind."""
    K = np.array([[500.0, 0, 159.5], [0, 500.0, 119.5], [0, 0, 1]])
    corners = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (1, 1.1)])
    faces = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]
    )
    out = GLRenderer().render([Mesh(corners, faces, 1)], K, 320, 240)
    assert out.solo_pixels[1] == (out.mask == 1).sum() == 50 * 50
    assert np.allclose(out.depth[out.mask == 1], 1.0)


def _plane(z: float, shape=(240, 320)) -> np.ndarray:
    return np.full(shape, z, np.float32)


def test_none_leaves_depth_alone():
    depth = _plane(0.8)
    assert np.array_equal(
        apply_noise(depth, noise_parameters("none"), np.random.default_rng(0)), depth
    )


def test_gaussian_is_zero_mean_with_the_recorded_sigma():
    params = noise_parameters("gaussian")
    depth = _plane(0.9, (480, 640))
    error = apply_noise(depth, params, np.random.default_rng(0)) - depth
    assert abs(error.mean()) < 4 * params["sigma"] / np.sqrt(error.size)
    assert error.std() == pytest.approx(params["sigma"], rel=0.02)


def _kinect_sigma(p, z):
    axial = p["axial_a"] + p["axial_b"] * (z - p["axial_z0"]) ** 2
    step = z**2 * p["disparity_step_px"] / (p["baseline"] * p["focal_px"])
    return np.sqrt(axial**2 + step**2 / 12)


def test_kinect_axial_noise_grows_with_depth_as_documented():
    p = noise_parameters("kinect", 640)
    rng = np.random.default_rng(1)
    spreads = []
    for z in (0.6, 1.0, 1.6):
        error = apply_noise(_plane(z, (480, 640)), p, rng) - z
        spreads.append(error.std())
        assert abs(error.mean()) < 0.1 * _kinect_sigma(p, z)
        assert error.std() == pytest.approx(_kinect_sigma(p, z), rel=0.1)
    assert spreads[0] < spreads[1] < spreads[2]


def test_kinect_depth_is_quantised_in_disparity_steps():
    p = noise_parameters("kinect", 640)
    noisy = apply_noise(_plane(1.2), p, np.random.default_rng(2))
    steps = p["baseline"] * p["focal_px"] / noisy[noisy > 0] / p["disparity_step_px"]
    assert np.abs(steps - np.round(steps)).max() < 1e-3
    assert len(np.unique(noisy)) < 30  # a handful of levels, not a continuum


def test_kinect_holes_sit_on_the_far_side_of_depth_edges():
    p = noise_parameters("kinect", 640)
    depth = _plane(1.0)
    depth[:, 160:] = 0.8  # a step 20 cm nearer
    noisy = apply_noise(depth, p, np.random.default_rng(3))
    holes = noisy == 0
    assert not holes[:, :158].any() and not holes[:, 161:].any()
    # the far pixels next to the step: holes with the recorded probability
    assert holes[:, 159].mean() == pytest.approx(p["edge_hole_probability"], abs=0.1)


def test_kinect_lateral_jitter_moves_edges_by_subpixel_amounts():
    p = {**noise_parameters("kinect", 640), "edge_hole_probability": 0.0}
    depth = _plane(1.0)
    depth[:, 160:] = 0.8
    noisy = apply_noise(depth, p, np.random.default_rng(4))
    near_in_far_column = (np.abs(noisy[:, 159] - 0.8) < 0.05).mean()
    # P(round(N(0, 0.5)) = +1) = 0.159: that share of the column reads its right neighbour
    assert near_in_far_column == pytest.approx(0.159, abs=0.04)
    assert (np.abs(noisy[:, :150] - 1.0) < 0.05).all()


def test_out_of_range_reads_nothing_and_millimetres_round():
    p = noise_parameters("kinect", 640)
    assert not apply_noise(_plane(0.3), p, np.random.default_rng(5)).any()
    assert to_millimetres(np.array([0.0, 0.0014, 0.8016, 70.0])).tolist() == [0, 1, 802, 65535]


def test_sample_records_its_noise_parameters():
    scene = generate_scene(GeneratorConfig(resolution=(160, 120), noise="kinect"), 0, 0)
    assert scene.sample.noise == noise_parameters("kinect", 160)


def test_one_camera_module_round_trips():
    """tcgen.Camera's conversions agree with each other: a pixel back-projected at its depth
    projects to itself, world and camera frames invert, `points` is `backproject` per pixel."""
    camera = Camera(
        64, 48, [50.0, 0, 31.5, 0, 52.0, 23.5, 0, 0, 1], Pose([0.1, -0.2, 0.8], [1.0, 0, 0, 0])
    )
    depth = np.full((48, 64), 750, dtype=np.uint16)
    depth[10, 20] = 0  # a hole
    np.testing.assert_array_equal(depth_m(depth)[0, 0], np.float32(0.75))
    assert depth_m(depth_m(depth)).dtype == np.float32  # metres stay metres
    uv = np.array([33.0, 7.0])
    point = camera.backproject(uv, depth)
    np.testing.assert_allclose(point[2], 0.75)
    np.testing.assert_allclose(camera.project(point[None])[0], uv, atol=1e-9)
    np.testing.assert_allclose(camera.points(depth)[7, 33], point, atol=1e-6)
    assert camera.backproject(np.array([20.0, 10.0]), depth) is None
    assert camera.backproject(np.array([99.0, 10.0]), depth) is None
    world = camera.to_world(point[None])
    np.testing.assert_allclose(camera.to_camera(world)[0], point, atol=1e-12)
    np.testing.assert_allclose(
        camera.camera_from_world @ camera.world_from_camera, np.eye(4), atol=1e-12
    )
    # looking straight down from 0.8 m (a half turn about x): depth 0.75 is 5 cm above z = 0
    np.testing.assert_allclose(world[0, 2], 0.05, atol=1e-9)
