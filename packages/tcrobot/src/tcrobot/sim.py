"""Executing a plan in pybullet and scoring it as DESIGN.md's "Metrics" defines success.

The scene is rebuilt from the sample's seed and index with tcgen, so meshes and poses are the
exact ones the depth was rendered from. The gripper is kinematic: two finger pads go to the
planned pick pose and carry the part rigidly to the planned place pose. Success is DESIGN.md's:
the built tool's volumetric IoU with the reference tool (as it lies in the tool scene), moved
so that their joint points coincide, is at least 0.5, by exact manifold3d booleans. What a
real gripper would run into is recorded (a grasp wider than the gripper opens, a pad landing
on the part or a neighbour, nothing between the pads, the built tool sinking into a part or
the table) and fails a trial only in strict mode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import manifold3d as m3d
import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation
from tcgen.construct import Table
from tcgen.generate import Scene
from tcgen.geometry import apply
from tcgen.sample import Symmetry

from .grasp import Gripper
from .plan import Plan

SUCCESS_IOU = 0.5
PAD_TOLERANCE = 0.002  # m a finger pad may press into something: contact, mesh margins
PART_TOLERANCE = 0.005  # m the built tool may press into another part
TABLE_TOLERANCE = 0.01  # m the built tool may press into the table (it settles when let go)
TABLE_HALF_SIZE = 0.5
PICK_RADIUS_PX = 3  # window about a pick's pixel in which the picked part is looked up
AXIS_STEPS = 72  # a symmetry axis's turns sampled every 5 degrees for a part's attach images


@dataclass
class Outcome:
    """How one plan fared; `reason` says why it failed (None on success)."""

    success: bool
    iou: float
    fitness: float  # the labelled fitness of the chosen pair: what a perfect build scores
    reason: str | None = None
    problems: list[str] = field(default_factory=list)  # grasp or placement trouble seen
    built: list[int] = field(default_factory=list)  # the scene parts picked, as the plan's pair
    # world-from-part poses (4x4) of the built parts after placing, for pictures and checks
    placed_poses: list[np.ndarray] = field(default_factory=list, repr=False, compare=False)


def _pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    return T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_quat().tolist()


def _matrix(position, orientation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(orientation).as_matrix()
    T[:3, 3] = position
    return T


def _as34(T: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(T[:3, :4], dtype=np.float64)


class Workcell:
    """One pybullet DIRECT client: the table, the parts as they lie, two finger pads."""

    def __init__(self) -> None:
        self.client = pb.connect(pb.DIRECT)

    def _body(self, pieces: list[np.ndarray], T: np.ndarray) -> int:
        c = self.client
        shapes = [
            pb.createCollisionShape(pb.GEOM_MESH, vertices=p.tolist(), physicsClientId=c)
            for p in pieces
        ]
        n = len(shapes) - 1
        position, orientation = _pose(T)
        return pb.createMultiBody(
            0,
            shapes[0],
            basePosition=position,
            baseOrientation=orientation,
            linkMasses=[0] * n,
            linkCollisionShapeIndices=shapes[1:],
            linkVisualShapeIndices=[-1] * n,
            linkPositions=[[0, 0, 0]] * n,
            linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=[[0, 0, 0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=[pb.JOINT_FIXED] * n,
            linkJointAxis=[[0, 0, 1]] * n,
            physicsClientId=c,
        )

    def _box(self, half: list[float]) -> int:
        c = self.client
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        return pb.createMultiBody(0, shape, basePosition=[0, 0, -10], physicsClientId=c)

    def load(self, scene: Scene, gripper: Gripper) -> None:
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        self.table = self._box([TABLE_HALF_SIZE, TABLE_HALF_SIZE, 0.02])
        pb.resetBasePositionAndOrientation(
            self.table, [0, 0, -0.02], [0, 0, 0, 1], physicsClientId=c
        )
        self.parts = [
            self._body(cand.pieces, T)
            for cand, T in zip(scene.table.candidates, scene.parts_world, strict=True)
        ]
        g = gripper
        self.pads = [
            self._box([g.finger_width / 2, g.finger_thickness / 2, g.finger_length / 2])
            for _ in range(2)
        ]
        self.gripper = g

    def move(self, body: int, T: np.ndarray) -> None:
        position, orientation = _pose(T)
        pb.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=self.client)

    def pose(self, body: int) -> np.ndarray:
        return _matrix(*pb.getBasePositionAndOrientation(body, physicsClientId=self.client))

    def depth_into(self, a: int, b: int) -> float:
        """How far bodies a and b interpenetrate (0 when apart)."""
        points = pb.getClosestPoints(a, b, 0.0, physicsClientId=self.client)
        return max([-p[8] for p in points], default=0.0)

    def touches(self, a: int, b: int, within: float = 0.0) -> bool:
        return bool(pb.getClosestPoints(a, b, within, physicsClientId=self.client))

    def grasp_problem(self, part: int, pick: np.ndarray, width: float) -> str | None:
        """Why the pads opened to `width` at `pick` cannot hold the part (None if they can)."""
        g = self.gripper
        for side, pad in zip((-1, 1), self.pads, strict=True):
            offset = np.eye(4)
            offset[:3, 3] = [0.0, side * (width + g.finger_thickness) / 2, -g.finger_length / 2]
            self.move(pad, pick @ offset)
        for name, body in [("the part", part), ("the table", self.table)] + [
            (f"part {k}", b) for k, b in enumerate(self.parts) if b != part
        ]:
            depth = max(self.depth_into(pad, body) for pad in self.pads)
            if depth > PAD_TOLERANCE:
                return f"a finger pad lands {1000 * depth:.0f} mm into {name}"
        gap = self._box([g.finger_width / 2, width / 2, g.finger_length / 2])
        offset = np.eye(4)
        offset[:3, 3] = [0.0, 0.0, -g.finger_length / 2]
        self.move(gap, pick @ offset)
        held = self.touches(gap, part)
        pb.removeBody(gap, physicsClientId=self.client)
        for pad in self.pads:
            self.move(pad, _matrix([0, 0, -10], [0, 0, 0, 1]))
        return None if held else "nothing of the part between the finger pads"

    def placement_problems(self, body: int, pair: tuple[int, int]) -> list[str]:
        """What a placed part sinks into: the table, or a part that is not being built with."""
        out = []
        sink = self.depth_into(body, self.table)
        if sink > TABLE_TOLERANCE:
            out.append(f"placed {1000 * sink:.0f} mm into the table")
        for k, other in enumerate(self.parts):
            if k not in pair and (depth := self.depth_into(body, other)) > PART_TOLERANCE:
                out.append(f"placed {1000 * depth:.0f} mm into part {k}")
        return out


_WORKCELL: Workcell | None = None


def workcell() -> Workcell:
    """This process's workcell, made on first use."""
    global _WORKCELL
    if _WORKCELL is None:
        _WORKCELL = Workcell()
    return _WORKCELL


def _joint_of_pair(table: Table, pair: tuple[int, int]) -> np.ndarray:
    """The reference tool's joint (tool frame) for this pair's construction, else the target's."""
    c = table.construction_of(*pair)
    if c is None:
        c = table.construction_of(*table.target)
    return table.joints[c]


def attach_images(symmetry: Symmetry | None) -> np.ndarray:
    """(M, 3) part-frame points that the part's symmetries carry its attach point (the frame's
    origin) to, the origin first: the turns map the part onto itself, so a cut face at any of
    them builds the same tool (a rod placed end for end is the same rod)."""
    if symmetry is None:
        return np.zeros((1, 3))
    centre = np.asarray(symmetry["center"], dtype=np.float64)
    turns = Rotation.concatenate(
        [Rotation.identity(), *(Rotation.from_quat(q) for q in symmetry["turns"])]
    )
    if symmetry["axis"] is not None:
        axis = np.asarray(symmetry["axis"], dtype=np.float64)
        theta = np.arange(AXIS_STEPS) * (2 * np.pi / AXIS_STEPS)
        twists = Rotation.from_rotvec(theta[:, None] * axis / np.linalg.norm(axis))
        turns = Rotation.concatenate([twists * t for t in turns])
    return turns.apply(-centre) + centre


def built_and_reference(
    scene: Scene, pair: tuple[int, int], finals: list[np.ndarray], meet: np.ndarray
) -> tuple[list[m3d.Manifold], m3d.Manifold]:
    """The pair's two parts at their final world poses, and the reference tool moved so that
    its joint lies on theirs: the two shapes the IoU compares, and a picture draws.

    The built tool's joint is where the parts' true attach points came to lie, averaged; of a
    symmetric part, the image of its attach point under its symmetries that lies nearest the
    plan's meeting point (the end the plan meant). A part that fills no role has no attach
    point, and the plan's meeting point stands in for it.
    """
    table = scene.table
    parts = [
        table.candidates[k].solid.transform(_as34(T)) for k, T in zip(pair, finals, strict=True)
    ]
    ends = []
    for k, T in zip(pair, finals, strict=True):
        if not table.candidates[k].roles:
            ends.append(meet)
            continue
        images = apply(T, attach_images(scene.sample.parts[k].symmetry))
        ends.append(images[np.argmin(np.linalg.norm(images - meet, axis=1))])
    joint_built = np.mean(ends, axis=0)
    joint_ref = apply(scene.tool_world, _joint_of_pair(table, pair)[None])[0]
    ref_T = scene.tool_world.copy()
    ref_T[:3, 3] += joint_built - joint_ref
    return parts, table.tool.solid.transform(_as34(ref_T))


def built_iou(
    scene: Scene, pair: tuple[int, int], finals: list[np.ndarray], meet: np.ndarray
) -> float:
    """IoU of the two parts at their final world poses with the reference, joints together."""
    parts, reference = built_and_reference(scene, pair, finals, meet)
    built = parts[0] + parts[1]
    inter = (built ^ reference).volume()
    union = built.volume() + reference.volume() - inter
    return float(inter / union) if union > 0 else 0.0


def part_under(scene: Scene, point_world: np.ndarray, radius: int = PICK_RADIUS_PX) -> int | None:
    """The scene part whose pixels lie under a world point in the parts image, if any.

    A model's plan indexes its own detections, not the scene's parts: the part the gripper
    closes on is the one seen at its pick point (the most common instance id in a small
    window about the point's pixel, since a grasp centre on a thin part can fall a pixel off).
    """
    camera = scene.sample.camera
    point_cam = camera.to_camera(np.asarray(point_world, dtype=np.float64)[None])[0]
    if point_cam[2] <= 0:
        return None
    u, v = (round(c) for c in camera.project(point_cam)[0])
    mask = scene.sample.parts_mask
    window = mask[max(0, v - radius) : v + radius + 1, max(0, u - radius) : u + radius + 1]
    ids = window[window > 0]
    if ids.size == 0:
        return None
    mask_id = int(np.bincount(ids).argmax())
    return next((k for k, p in enumerate(scene.sample.parts) if p.mask_id == mask_id), None)


def execute(
    scene: Scene, plan: Plan, gripper: Gripper | None = None, strict: bool = False
) -> Outcome:
    """Pick, turn and place both parts of the plan in pybullet, then score the built tool.

    What a real gripper would run into (a grasp wider than it opens, a pad landing on
    something, nothing between the pads, the built tool sinking into a part or the table) is
    recorded; it fails the trial only when `strict`, since DESIGN.md's criterion is the built
    tool's shape alone.
    """
    gripper = gripper or Gripper()
    picked = [part_under(scene, step.pick[:3, 3]) for step in plan.parts]
    if picked[0] is None or picked[1] is None or picked[0] == picked[1]:
        why = "no part under a pick" if None in picked else "both picks on one part"
        return Outcome(False, 0.0, 0.0, why)
    pair = (picked[0], picked[1])
    fitness = float(scene.sample.pair(*pair).fitness)
    cell = workcell()
    cell.load(scene, gripper)
    problems: list[str] = []
    for k, step in zip(pair, plan.parts, strict=True):
        if not step.grasp.feasible or step.grasp.width > gripper.opening:
            problems.append(
                f"part {k}: {1000 * step.grasp.width:.0f} mm is wider than the "
                f"gripper opens ({1000 * gripper.opening:.0f} mm)"
            )
        body = cell.parts[k]
        problem = cell.grasp_problem(body, step.pick, step.grasp.width)
        if problem is not None:
            problems.append(f"part {k}: {problem}")
        cell.move(body, step.motion @ cell.pose(body))
        problems += [f"part {k}: {p}" for p in cell.placement_problems(body, pair)]
    finals = [cell.pose(cell.parts[k]) for k in pair]
    iou = built_iou(scene, pair, finals, plan.build_point)
    built = list(pair)
    if strict and problems:
        return Outcome(False, iou, fitness, problems[0], problems, built, finals)
    if iou < SUCCESS_IOU:
        why = f"IoU {iou:.2f} < {SUCCESS_IOU}"
        return Outcome(False, iou, fitness, why, problems, built, finals)
    return Outcome(True, iou, fitness, None, problems, built, finals)
