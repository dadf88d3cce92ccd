"""From a prediction to a construction plan: grasps, snapped rotations, attach-point matching.

The steps (docs/robot.md has the why of each):
1. fit the table in the parts depth, find each chosen part's pixels in its box;
2. its minimum enclosing rectangle on the table, and a top-down grasp across its long side;
3. the rotations into the table frame, snapped so the rectangles end parallel or perpendicular;
4. the attach points in 3D (the oracle knows them; from a model's pixels they are estimated);
5. the first part goes to a free spot on the table, the second so its attach point meets the
   first's, both lifted so the built tool rests on the table;
6. everything out in world coordinates: pick and place poses of the gripper, widths, footprint.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from tcgen import Camera
from tcgen.camera import depth_m
from tcgen.geometry import canonical_quat

from .grasp import Grasp, Gripper, Rectangle, min_area_rect, plan_grasp
from .perception import PerceptionError, View, perceive
from .prediction import Prediction
from .snapping import TOLERANCE as SNAP_TOLERANCE
from .snapping import snap

PLAN_SCHEMA_VERSION = 1
TABLE_HALF_SIZE = 0.5  # m: the 1 m x 1 m workbench, centred under the world origin
GRID = 0.005  # m: cells of the free-space map
BUILD_CLEARANCE = 0.02  # m kept between the built tool and anything else on the table
LIFT = 0.002  # m: the built tool is placed this far above the table, then let go
ATTACH_RADIUS_PX = 3  # pixels around an attach pixel whose heights say how thick the part is
MAX_POINTS = 400  # per part, for the built tool's shape


@dataclass
class PlannedPart:
    """One part of the plan; poses are 4x4, world frame."""

    index: int
    box: np.ndarray
    rectangle: Rectangle  # table frame
    grasp: Grasp  # table frame
    attach: np.ndarray  # (3,) world: the attach point as the part lies
    rotation: np.ndarray  # 3x3 world: the snapped turn from table pose to tool pose
    predicted_rotation: np.ndarray  # 3x3 world
    yaw_correction: float  # radians, what snapping added about the table normal
    pick: np.ndarray  # world-from-gripper at the grasp
    place: np.ndarray  # world-from-gripper when letting go
    footprint: np.ndarray  # (N, 2) world xy outline of the placed part

    @property
    def motion(self) -> np.ndarray:
        """World transform carrying the part from the table into the built tool."""
        return self.place @ np.linalg.inv(self.pick)

    @property
    def tilt(self) -> float:
        """Radians the part's up direction turns: 0 for a pure turn about the vertical."""
        return float(np.arccos(np.clip(self.rotation[2, 2], -1.0, 1.0)))


@dataclass
class Plan:
    """A construction plan for one pair, robot-agnostic, world coordinates."""

    pair: tuple[int, int]
    score: float
    parts: list[PlannedPart]  # in order: the first is placed, the second brought to it
    build_point: np.ndarray  # (3,) world: where the two attach points meet
    built_footprint: np.ndarray  # (N, 2) world xy outline of the built tool
    table: dict[str, Any]
    world_from_table: np.ndarray  # 4x4: the fitted table's frame
    problems: list[str] = field(default_factory=list)
    reference_footprint: np.ndarray | None = None  # (N, 2) world xy, from the tool depth

    @property
    def feasible(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        """The plan JSON (docs/robot.md has the schema)."""
        return {
            "schema_version": PLAN_SCHEMA_VERSION,
            "frame": "world",
            "pair": list(self.pair),
            "score": round(float(self.score), 6),
            "feasible": self.feasible,
            "problems": list(self.problems),
            "build_point": _r(self.build_point),
            "parts": [_part_dict(p, k, self.world_from_table) for k, p in enumerate(self.parts)],
            "built_footprint": _r(self.built_footprint),
            "reference_footprint": None
            if self.reference_footprint is None
            else _r(self.reference_footprint),
            "table": self.table,
        }


def _r(a: np.ndarray, digits: int = 6) -> list:
    return np.round(np.asarray(a, dtype=np.float64), digits).tolist()


def _pose_dict(T: np.ndarray) -> dict[str, list[float]]:
    return {
        "position": _r(T[:3, 3]),
        "orientation": _r(canonical_quat(Rotation.from_matrix(T[:3, :3]).as_quat())),
    }


def _quat(R: np.ndarray) -> list[float]:
    return _r(canonical_quat(Rotation.from_matrix(R).as_quat()))


def _part_dict(p: PlannedPart, order: int, world_from_table: np.ndarray) -> dict[str, Any]:
    return {
        "index": p.index,
        "order": order,
        "box": _r(p.box, 2),
        "attach_point": _r(p.attach),
        "rotation": _quat(p.rotation),
        "predicted_rotation": _quat(p.predicted_rotation),
        "yaw_correction_deg": round(float(np.degrees(p.yaw_correction)), 3),
        "tilt_deg": round(float(np.degrees(p.tilt)), 3),
        "rectangle": {
            "corners": _r(table_to_world(world_from_table, p.rectangle.corners())),
            "length": round(p.rectangle.length, 6),
            "width": round(p.rectangle.width, 6),
            "angle_deg": round(float(np.degrees(p.rectangle.angle)), 3),
        },
        "grasp": {
            "width": round(p.grasp.width, 6),
            "part_width": round(p.grasp.part_width, 6),
            "offset": round(p.grasp.offset, 6),
            "feasible": p.grasp.feasible,
        },
        "pick": _pose_dict(p.pick),
        "place": _pose_dict(p.place),
        "footprint": _r(p.footprint),
    }


def _to_table(view: View, R_cam: np.ndarray) -> np.ndarray:
    """A camera-frame rotation as the same rotation in the table frame."""
    R = view.table_from_camera[:3, :3].astype(np.float64)
    return R @ R_cam @ R.T


def _attach_from_pixel(view: View, mask: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """A part's attach point (table frame) from its pixel, as a model predicts it.

    The attach point is the centre of a cut face, inside the part's outline, so the surface
    the camera sees at that pixel is not it (taking it loses most builds). Taken instead: the
    point on the pixel's ray at half the part's height around that pixel, where the centre of
    a cut face seen edge-on lies.
    """
    rows, cols = np.nonzero(mask)
    d2 = (cols - uv[0]) ** 2 + (rows - uv[1]) ** 2
    near = d2 <= max(ATTACH_RADIUS_PX**2, d2.min())
    height = float(np.percentile(view.height[rows[near], cols[near]], 90))
    ray_cam = view.camera.ray(uv)[0]
    T = view.table_from_camera.astype(np.float64)
    origin, ray = T[:3, 3], T[:3, :3] @ ray_cam
    t = (0.5 * height - origin[2]) / ray[2]
    return origin + t * ray


@dataclass
class _Part:
    """What perception knows of one chosen part, table frame."""

    index: int
    box: np.ndarray
    points: np.ndarray  # (N, 3)
    rect: Rectangle
    grasp: Grasp
    attach: np.ndarray  # (3,)
    rotation: np.ndarray  # predicted, 3x3


def _perceive_part(
    view: View, prediction: Prediction, slot: int, gripper: Gripper
) -> tuple[_Part, np.ndarray]:
    """Pixels, rectangle, grasp, attach point and rotation of the pair's part `slot`."""
    index = prediction.pair[slot]
    box = prediction.boxes[index]
    mask = view.part_pixels(box)
    points = view.table_points[mask].astype(np.float64)
    pad = view.pixel_size(mask)
    rect = min_area_rect(points[:, :2], pad)
    grasp = plan_grasp(rect, points[:, :2], points[:, 2], pad, gripper)
    if prediction.attach_xyz is not None:
        T = view.table_from_camera.astype(np.float64)
        attach = T[:3, :3] @ prediction.attach_xyz[slot] + T[:3, 3]
    else:
        attach = _attach_from_pixel(view, mask, prediction.attach_uv[slot])
    R_cam = Rotation.from_quat(prediction.quaternions[slot]).as_matrix()
    part = _Part(index, box, points, rect, grasp, attach, _to_table(view, R_cam))
    return part, mask


def seen_volume(points: np.ndarray) -> np.ndarray:
    """The seen surface and its shadow on the table: a part's volume as the camera knows it."""
    if len(points) > MAX_POINTS:
        points = points[np.linspace(0, len(points) - 1, MAX_POINTS).astype(int)]
    floor = points.copy()
    floor[:, 2] = 0.0
    return np.concatenate([points, floor])


def _raster(xy: np.ndarray, origin: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """uint8 occupancy of points on a GRID raster whose cell (0, 0) is centred at origin."""
    img = np.zeros(shape, dtype=np.uint8)
    cells = np.rint((xy - origin) / GRID).astype(int)
    ok = (
        (cells[:, 0] >= 0)
        & (cells[:, 1] >= 0)
        & (cells[:, 0] < shape[1])
        & (cells[:, 1] < shape[0])
    )
    img[cells[ok, 1], cells[ok, 0]] = 1
    return img


def outline(xy: np.ndarray) -> np.ndarray:
    """(N, 2) outline polygon of a set of table points: their raster, closed, traced, and
    simplified to within a raster cell."""
    lo = xy.min(axis=0) - 3 * GRID
    shape = tuple(int(s) for s in np.ceil((xy.max(axis=0) + 3 * GRID - lo) / GRID)[::-1] + 1)
    img = cv2.morphologyEx(_raster(xy, lo, shape), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    contours, _ = cv2.findContours(img, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    largest = cv2.approxPolyDP(max(contours, key=cv2.contourArea), 1.0, True).reshape(-1, 2)
    return largest * GRID + lo


def _free_space(view: View, exclude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where on the table nothing stands (1) on the GRID raster, and the raster's origin.

    Free is table the camera saw, away from every object but `exclude` (the first part,
    which is lifted off before it is placed) by BUILD_CLEARANCE; unseen table is not free.
    """
    n = round(2 * TABLE_HALF_SIZE / GRID)
    origin = np.full(2, -TABLE_HALF_SIZE + GRID / 2)
    # every other pixel at 640 wide and more: still denser than the raster
    step = max(1, view.camera.width // 320)
    points = view.table_points[::step, ::step]
    on_table = (view.valid & (np.abs(view.smoothed_height) <= view.threshold))[::step, ::step]
    seen = _raster(points[on_table][:, :2], origin, (n, n))
    seen = cv2.morphologyEx(seen, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    objects = (view.objects() & ~exclude)[::step, ::step]
    objects = _raster(points[objects][:, :2], origin, (n, n))
    r = int(np.ceil(BUILD_CLEARANCE / GRID))
    blocked = cv2.dilate(objects, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2))
    return (seen & (1 - blocked)).astype(np.float32), origin


def _build_point(
    view: View, built: np.ndarray, exclude: np.ndarray, near: np.ndarray
) -> tuple[np.ndarray, bool]:
    """Where to meet the attach points: the free spot nearest `near` where the tool fits.

    `built` holds the built tool's points relative to the meeting point. Returns the meeting
    point (table frame) and whether the whole footprint is free there; if no spot is, the one
    with the most free footprint.
    """
    free, origin = _free_space(view, exclude)
    rel = np.rint(built[:, :2] / GRID).astype(int)
    lo, hi = np.minimum(rel.min(axis=0), 0), np.maximum(rel.max(axis=0), 0)
    kernel = np.zeros(tuple(hi - lo + 1)[::-1], dtype=np.float32)
    kernel[rel[:, 1] - lo[1], rel[:, 0] - lo[0]] = 1.0
    kernel = cv2.dilate(kernel, np.ones((3, 3), np.uint8))
    anchor = (int(-lo[0]), int(-lo[1]))
    fit = cv2.filter2D(free, -1, kernel, anchor=anchor, borderType=cv2.BORDER_CONSTANT)
    fit /= kernel.sum()
    n = free.shape[0]
    centres = origin + GRID * np.stack(np.meshgrid(np.arange(n), np.arange(n)), axis=-1)
    distance = np.linalg.norm(centres - near[:2], axis=-1)
    best = fit.max()
    candidates = np.where(fit >= best - 1e-4, distance, np.inf)
    row, col = np.unravel_index(int(np.argmin(candidates)), candidates.shape)
    point = np.array([*centres[row, col], -built[:, 2].min() + LIFT])
    return point, bool(best >= 1 - 1e-4)


def make_plan(
    prediction: Prediction,
    parts_depth: np.ndarray,
    camera: Camera,
    tool_depth: np.ndarray | None = None,
    gripper: Gripper | None = None,
    snap_tolerance: float = SNAP_TOLERANCE,
) -> Plan:
    """The construction plan for the prediction's pair; depth in metres or uint16 mm.

    `tool_depth` only adds the reference tool's outline; `snap_tolerance` (radians) is how far
    from parallel or perpendicular the rotated rectangles may be and still snap (0: never).
    """
    gripper = gripper or Gripper()
    view = perceive(depth_m(parts_depth), camera)
    perceived = [_perceive_part(view, prediction, slot, gripper) for slot in (0, 1)]
    # the larger part is the base that stays; the smaller one is brought to it
    perceived.sort(key=lambda pm: -pm[0].rect.length * pm[0].rect.width)
    (first, first_mask), (second, _) = perceived
    rotations, corrections = snap(
        [first.rotation, second.rotation],
        [first.rect.axis, second.rect.axis],
        [first.rect.sharpness, second.rect.sharpness],
        snap_tolerance,
    )
    built = np.concatenate(
        [
            (seen_volume(p.points) - p.attach) @ R.T
            for p, R in zip((first, second), rotations, strict=True)
        ]
    )
    meet, free = _build_point(view, built, first_mask, first.attach)
    problems = [] if free else ["no free space on the table for the built tool"]
    to_world = view.world_from_table
    planned = []
    for p, R, d in zip((first, second), rotations, corrections, strict=True):
        if not p.grasp.feasible:
            problems.append(
                f"part {p.index} is {1000 * p.grasp.part_width:.0f} mm wide everywhere: more "
                f"than the gripper's {1000 * gripper.opening:.0f} mm opening allows"
            )
        motion = np.eye(4)
        motion[:3, :3] = R
        motion[:3, 3] = meet - R @ p.attach
        pick = p.grasp.pose()
        placed = (seen_volume(p.points) - p.attach) @ R.T + meet
        planned.append(
            PlannedPart(
                index=p.index,
                box=p.box,
                rectangle=p.rect,
                grasp=p.grasp,
                attach=_apply(to_world, p.attach),
                rotation=_rotate(to_world, R),
                predicted_rotation=_rotate(to_world, p.rotation),
                yaw_correction=d,
                pick=to_world @ pick,
                place=to_world @ motion @ pick,
                footprint=_xy_world(to_world, outline(placed[:, :2])),
            )
        )
    return Plan(
        pair=prediction.pair,
        score=prediction.score,
        parts=planned,
        build_point=_apply(to_world, meet),
        built_footprint=_xy_world(to_world, outline(built[:, :2] + meet[:2])),
        table={
            "plane_rms_mm": round(1000 * view.plane_rms, 3),
            "height_threshold_mm": round(1000 * view.threshold, 3),
            "tilt_from_world_deg": round(
                float(np.degrees(np.arccos(np.clip(to_world[2, 2], -1, 1)))), 4
            ),
        },
        world_from_table=to_world,
        problems=problems,
        reference_footprint=_reference_footprint(tool_depth, view, prediction.tool_box),
    )


def _reference_footprint(
    tool_depth: np.ndarray | None, parts: View, box: np.ndarray | None
) -> np.ndarray | None:
    """The reference tool's outline on the table, from the tool depth; None without one."""
    if tool_depth is None:
        return None
    view = perceive(depth_m(tool_depth), parts.camera, parts)
    h, w = view.depth.shape
    try:
        mask = view.part_pixels(box if box is not None else np.array([0, 0, w, h], float))
    except PerceptionError:
        return None
    return _xy_world(view.world_from_table, outline(view.table_points[mask][:, :2]))


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return T[:3, :3] @ p + T[:3, 3]


def _rotate(T: np.ndarray, R: np.ndarray) -> np.ndarray:
    return T[:3, :3] @ R @ T[:3, :3].T


def table_to_world(T: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Table-frame points on the plane (N, 2), as world points (N, 3)."""
    pts = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)
    return pts @ T[:3, :3].T + T[:3, 3]


def _xy_world(T: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Table-frame points on the plane, as world xy."""
    return table_to_world(T, xy)[:, :2]
