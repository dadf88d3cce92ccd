"""Rectangles and grasps: a box at a known pose comes out where it is, whatever OpenCV says."""

from __future__ import annotations

import manifold3d as m3d
import numpy as np
import pytest
import tcrobot.grasp as grasp_module
from tcgen import GeneratorConfig
from tcgen.geometry import apply, invert
from tcgen.sensing import Mesh, camera_from_config, intrinsics, look_at, make_renderer
from tcgen.sensing.render import background_meshes
from tcgen.tools.base import to_arrays
from tcrobot.grasp import Gripper, min_area_rect, plan_grasp
from tcrobot.perception import perceive

BOX = (0.12, 0.04, 0.03)  # m: long, short, tall
RENDER = GeneratorConfig(resolution=(640, 480), noise="none")


def _render_box(yaw: float, centre: tuple[float, float], camera_tilt: float, azimuth: float):
    """Depth of a box lying at (centre, yaw) on the table, and the camera label."""
    vertices, faces = to_arrays(m3d.Manifold.cube(BOX, center=True))
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [centre[0], centre[1], BOX[2] / 2]
    distance = 0.9
    eye = np.array(
        [
            distance * np.sin(camera_tilt) * np.cos(azimuth),
            distance * np.sin(camera_tilt) * np.sin(azimuth),
            distance * np.cos(camera_tilt),
        ]
    )
    world_cam = look_at(eye, np.zeros(3), roll=0.7)
    cam_world = invert(world_cam)
    w, h = RENDER.size
    K = intrinsics(RENDER)
    view = make_renderer("egl").render(
        [*background_meshes(cam_world), Mesh(apply(cam_world @ T, vertices), faces, 1)], K, w, h
    )
    return view.depth, view.mask, camera_from_config(RENDER, world_cam)


def _angle_error(a: float, b: float) -> float:
    """Difference of two line directions, in degrees (a line has no front: mod 180)."""
    d = (np.degrees(a - b) + 90.0) % 180.0 - 90.0
    return abs(d)


@pytest.mark.parametrize(
    ("yaw_deg", "tilt_deg", "azimuth_deg"),
    [(0, 0, 0), (30, 20, 45), (-60, 30, 200), (90, 10, 120), (89.5, 25, 300), (-1, 28, 80)],
)
def test_box_rectangle_centre_angle_and_width(yaw_deg, tilt_deg, azimuth_deg):
    yaw = np.deg2rad(yaw_deg)
    centre = (0.03, -0.02)
    depth, mask, camera = _render_box(yaw, centre, np.deg2rad(tilt_deg), np.deg2rad(azimuth_deg))
    view = perceive(depth, camera)
    ys, xs = np.nonzero(mask == 1)
    pixels = view.part_pixels(np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float))
    points = view.table_points[pixels].astype(np.float64)
    rect = min_area_rect(points[:, :2], view.pixel_size(pixels))
    world = view.world_from_table[:3, :3] @ [*rect.centre, 0] + view.world_from_table[:3, 3]
    assert np.linalg.norm(world[:2] - centre) < 0.002
    assert _angle_error(rect.angle, yaw) < 2.0
    assert abs(rect.width - BOX[1]) < 0.002
    assert abs(rect.length - BOX[0]) < 0.003
    assert -np.pi / 2 < rect.angle <= np.pi / 2


def _other_convention(real):
    """minAreaRect reporting the same rectangle with its sides swapped and angle moved by 90
    degrees: what OpenCV before 4.5.1 ([-90, 0)) and after (0, 90]) disagree on."""

    def swapped(points):
        (cx, cy), (w, h), a = real(points)
        return (cx, cy), (h, w), a - 90.0

    return swapped


@pytest.mark.parametrize("yaw_deg", [0.0, 17.0, 45.0, 89.0, 90.0, -44.0, -89.9, 135.0])
def test_rectangle_is_the_same_whatever_the_angle_convention(monkeypatch, yaw_deg):
    rng = np.random.default_rng(0)
    local = rng.uniform([-0.06, -0.015], [0.06, 0.015], size=(500, 2))
    a = np.deg2rad(yaw_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    xy = local @ R.T + [0.1, 0.2]
    first = min_area_rect(xy)
    monkeypatch.setattr(
        grasp_module.cv2, "minAreaRect", _other_convention(grasp_module.cv2.minAreaRect)
    )
    second = min_area_rect(xy)
    assert np.allclose(first.centre, second.centre, atol=1e-6)
    assert first.length == pytest.approx(second.length, abs=1e-6)
    assert first.width == pytest.approx(second.width, abs=1e-6)
    assert first.angle == pytest.approx(second.angle, abs=1e-6)
    assert _angle_error(first.angle, a) < 1.0
    assert first.length > first.width


def _grid(x: tuple[float, float], y: tuple[float, float], step: float = 0.002) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(*x, step), np.arange(*y, step))
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


def test_grasp_closes_across_the_long_side_at_the_centre():
    xy = _grid((0.0, 0.15), (0.0, 0.03))
    rect = min_area_rect(xy)
    g = plan_grasp(rect, xy, np.full(len(xy), 0.02), 0.0, Gripper())
    assert g.feasible and g.offset == 0.0
    assert np.allclose(g.centre[:2], rect.centre, atol=1e-3)
    assert g.centre[2] == pytest.approx(0.01)
    assert g.part_width == pytest.approx(0.028, abs=1e-3)  # grid points span 28 mm of 30
    assert g.width == pytest.approx(g.part_width + 2 * Gripper().clearance)
    pose = g.pose()
    assert np.allclose(pose[:3, 2], [0, 0, -1])  # approach straight down
    assert abs(pose[:3, 1] @ [*rect.axis, 0]) < 1e-9  # closing line across the long side
    assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)


def test_grasp_too_wide_at_the_centre_moves_to_the_nearest_part_that_fits():
    head = _grid((0.0, 0.1), (-0.045, 0.045))  # a 90 mm plate
    stem = _grid((0.1, 0.2), (-0.015, 0.015))  # with a 30 mm handle
    xy = np.concatenate([head, stem])
    rect = min_area_rect(xy)
    g = plan_grasp(rect, xy, np.full(len(xy), 0.02), 0.0, Gripper())
    assert g.feasible and g.offset != 0.0
    assert g.part_width < 0.035
    assert 0.1 < g.centre[0] < 0.2  # on the handle


def test_grasp_of_a_part_wider_than_the_gripper_everywhere_is_not_feasible():
    xy = _grid((0.0, 0.12), (0.0, 0.1))
    rect = min_area_rect(xy)
    g = plan_grasp(rect, xy, np.full(len(xy), 0.02), 0.0, Gripper())
    assert not g.feasible
    assert plan_grasp(rect, xy, np.full(len(xy), 0.02), 0.0, Gripper(opening=0.13)).feasible
