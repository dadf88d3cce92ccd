"""The geometry branch in the table frame: each object's pose from a top-down height map of it.

For each candidate part and the tool: the image's table is fitted from its depth (`table.py`), a
height map of `table_part` (`table_tool`) metres a side is made about where the box centre's ray
meets the table, and a small CNN that keeps the layout reads it and answers, in the crop's frame
(`poses.py`): which face is down and which end is which (12 classes), the heading modulo a half
turn, a small tilt, and for a part its attach point (a 3-vector in the crop frame, one per
class: which end is the cut decides where it is). The answer is the top class's; rotations go
back to the camera frame through the fitted table, attach points are projected with K.

While training, every crop is turned by a random angle about the table's normal; the targets
are turned with it, which in the table frame is exact.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..config import ModelConfig
from .attach_maps import AttachMaps
from .geometry import CROP, CropNet, ObjectGeometry
from .poses import CLASSES, ENDS, axis_angle, compose, decompose, end_of, yaw_of
from .rotations import rot_z
from .sizes import END_DIM, end_sizes, footprint, object_sizes
from .table import Scene, Views, box_owners, box_rays, project, scenes, top_down

# metres: each crop also goes in as "higher than this" masks, one channel a level. Normalisation
# layers take out a crop's overall scale, and with it how tall a part is, which is what tells the
# face it lies on (a 2.5 x 2 cm handle on its side or on its back)
HEIGHT_LEVELS = (0.005, 0.01, 0.015, 0.02, 0.03, 0.04, 0.06)
WIDTHS = {"logits": CLASSES * ENDS, "doubled": CLASSES * 2, "tilt": CLASSES * 2}
ATTACH = CLASSES * ENDS * 3
AXIS_NOISE = math.radians(5.0)  # training jitter of the second look's turn
REFINE_NOISE = 0.01  # m: training jitter of the close-up's centre on the table


@dataclass
class Poses:
    """One kind of object's raw answers, in each crop's frame, and what maps them back."""

    logits: Tensor  # (N, 6, 2) face down x end
    doubled: Tensor  # (N, 6, 2) (cos 2 yaw, sin 2 yaw) per face
    tilt: Tensor  # (N, 6, 2) the up axis's table-plane components per face
    attach: Tensor | None  # (N, 6, 2, 3) attach point in units of `side`, heading-aligned
    frames: Tensor  # (N, 3, 3) camera_from_crop: the fitted table's axes turned by the crop's angle
    centres: Tensor  # (N, 3) camera frame, metres: where each crop is centred on the table
    K: Tensor  # (N, 3, 3) of each object's image
    side: float  # metres
    axis: Tensor | None = None  # (N, 2) the first look's (cos 2a, sin 2a) of the heading
    axis_frames: Tensor | None = None  # (N, 3, 3) camera_from_crop of that first look
    embedding: Tensor | None = None  # (N, D) the second look's hidden vector: the object's shape
    attach_in_crop: bool = False  # attach in the second look's crop frame, not heading-aligned
    # the close-up (`TableGeometry.refine`): its raw answer in units of `refine_side`, its frame
    # (camera_from_close-up) and centre on the table, and the attach point it makes (camera)
    refine_local: Tensor | None = None  # (N, 3)
    refine_frames: Tensor | None = None  # (N, 3, 3)
    refine_centres: Tensor | None = None  # (N, 3)
    refined: Tensor | None = None  # (N, 3)
    refine_side: float = 0.0
    # the face look (`TableGeometry.read_face`): its (N, 6) logits of the face down, read on a
    # crop turned by `face_yaw` (N,), the second look's heading with its end
    faces: Tensor | None = None
    face_yaw: Tensor | None = None
    # (N, SIZE_DIM) each object's sizes along and across its heading and its footprint's area
    # and volume (`sizes.py`), for the pairs' size term
    sizes: Tensor | None = None

    def subset(self, keep: Tensor) -> Poses:
        """The objects where `keep` (N,) is True."""
        return dataclasses.replace(
            self,
            **{
                f.name: getattr(self, f.name)[keep]
                for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), Tensor)
            },
        )

    def answer(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The top class's (N, 3, 3) camera-frame rotations, and that class (face, end) and
        heading (radians, crop frame)."""
        flat = self.logits.flatten(1).argmax(-1)
        face, end = flat // ENDS, flat % ENDS
        rows = torch.arange(len(flat), device=flat.device)
        yaw = yaw_of(axis_angle(self.doubled[rows, face]), end)
        if self.faces is not None:  # the face look's face, at the end the second look saw
            face = self.faces.argmax(-1)
            axis = axis_angle(self.doubled[rows, face])
            end = end_of(yaw, axis)
            yaw = yaw_of(axis, end)
        return self.frames @ compose(face, yaw, self.tilt[rows, face]), face, end, yaw

    def points(self, face: Tensor, end: Tensor, yaw: Tensor) -> Tensor:
        """(N, 3) camera-frame attach points of the given classes and headings."""
        assert self.attach is not None
        rows = torch.arange(len(face), device=face.device)
        local = self.attach[rows, face, end]
        if not self.attach_in_crop:
            local = (rot_z(yaw) @ local[..., None])[..., 0]
        local = local * self.side
        return self.centres + (self.frames @ local[..., None])[..., 0]


class TableGeometry(nn.Module):
    """Top-down height maps of the parts and the tool -> `ObjectGeometry` (`assemble` makes the
    pairs' outputs, as for the image-plane branch)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.depth_scale = cfg.depth_scale
        self.part_side, self.tool_side = cfg.table_part, cfg.table_tool
        pose = sum(WIDTHS.values())
        channels = 1 + len(HEIGHT_LEVELS)
        width, self.cells = cfg.table_width, cfg.table_cells
        self.tool_cells = cfg.table_tool_cells or cfg.table_cells
        # with heatmaps, the part's second look regresses only each class's attach height
        self.part_points = None
        attach = ATTACH
        if cfg.table_attach == "heatmap":
            attach = CLASSES * ENDS
            self.part_points = AttachMaps(width, 2 * width, attach, self.cells, cfg.norm)
        self.part_net = CropNet(
            pose + attach, cfg.norm, width=width, channels=channels, cells=self.cells
        )
        self.tool_net = CropNet(
            pose, cfg.norm, width=width, channels=channels, cells=self.tool_cells
        )
        self.refine_side = cfg.table_refine
        self.measure = cfg.pair_size or cfg.pair_family
        self.ends = cfg.pair_ends
        self.part_refine = None
        if self.refine_side:
            self.part_refine = CropNet(3, cfg.norm, width=width, channels=channels)
        self.part_face = None
        if cfg.table_face:
            self.part_face = CropNet(CLASSES, cfg.norm, width=width, channels=channels)
        self.part_axis = CropNet(2, cfg.norm, width=width, channels=channels)
        self.tool_axis = CropNet(2, cfg.norm, width=width, channels=channels)
        self.register_buffer(
            "levels", torch.tensor(HEIGHT_LEVELS) / cfg.depth_scale, persistent=False
        )
        nets = (
            self.part_net,
            self.tool_net,
            self.part_axis,
            self.tool_axis,
            self.part_refine,
            self.part_face,
        )
        for net in filter(None, nets):
            with torch.no_grad():  # start at even odds, no tilt, attach at the centre
                net.mlp[-1].weight.mul_(0.01)
                net.mlp[-1].bias.zero_()

    def look(self, maps: Tensor, net: CropNet) -> tuple[Tensor, Tensor, tuple[Tensor, Tensor]]:
        """(answers, hidden vector, feature maps) of `net` on height maps and their "higher
        than" masks."""
        return net.embed(torch.cat([maps, (maps > self.levels.view(1, -1, 1, 1)).to(maps)], 1))

    def read(
        self,
        nets: tuple[CropNet, CropNet],
        view: Scene,
        K: Tensor,
        boxes: list[Tensor],
        side: float,
        cells: int,
        attach: bool,
        points: AttachMaps | None = None,
    ) -> Poses:
        tables = view.tables
        heights = view.heights / self.depth_scale
        owner = box_owners(boxes)
        centres = tables.under(box_rays(torch.cat(boxes), K[owner]), owner)
        angles = torch.zeros(len(owner), device=heights.device, dtype=heights.dtype)
        if self.training:
            angles = torch.rand_like(angles) * (2 * math.pi)
        # a first look finds the heading modulo a half turn; the second reads a crop turned onto
        # it, so that face and end are told apart on a part lying along the crop's x axis
        axis, *_ = self.look(
            top_down(view, heights, K, owner, centres, angles, side, CROP), nets[0]
        )
        turned = angles + axis_angle(axis.detach())
        if self.training:  # the first look is a few degrees off: the second learns to correct it
            turned = turned + torch.randn_like(turned) * AXIS_NOISE
        maps = top_down(view, heights, K, owner, centres, turned, side, cells)
        out, embedding, levels = self.look(maps, nets[1])
        n = len(out)
        pose = sum(WIDTHS.values())
        logits, doubled, tilt = out[:, :pose].split(list(WIDTHS.values()), -1)
        where = None
        if attach:
            where = out[:, pose:].reshape(n, CLASSES, ENDS, -1)
            if points is not None:  # (x, y) from the heatmaps, the height regressed
                where = torch.cat([points(*levels).view(n, CLASSES, ENDS, 2), where], -1)
        sizes = None
        if self.measure:
            extents = object_sizes(view, torch.cat(boxes), owner, centres, turned)
            sizes = torch.cat([extents, footprint(maps[:, 0] * self.depth_scale, side / cells)], 1)
        poses = Poses(
            logits.view(n, CLASSES, ENDS),
            doubled.view(n, CLASSES, 2),
            tilt.view(n, CLASSES, 2),
            where,
            tables.frames[owner] @ rot_z(turned),
            centres,
            K[owner],
            side,
            axis,
            tables.frames[owner] @ rot_z(angles),
            embedding,
            attach_in_crop=points is not None,
            sizes=sizes,
        )
        if attach and self.part_face is not None:
            poses = self.read_face(poses, view, heights, K, owner, turned)
        if attach and self.part_refine is not None:
            poses = self.refine(poses, view, heights, K, owner, turned)
        return poses

    def read_tool(self, view: Scene, K: Tensor, boxes: list[Tensor]) -> Poses:
        """The tool's two looks (no attach point)."""
        return self.read(
            (self.tool_axis, self.tool_net), view, K, boxes, self.tool_side, self.tool_cells, False
        )

    def read_face(
        self, poses: Poses, view: Scene, heights: Tensor, K: Tensor, owner: Tensor, turned: Tensor
    ) -> Poses:
        """A third look at the whole part, turned onto the second look's heading with its end,
        so that the part's x axis points along the crop's: which face is down, given the end.
        The second look tells 12 (face, end) classes on a part that may point either way; this
        one tells 6 faces on a part that always points the same way."""
        with torch.no_grad():
            *_, yaw = poses.answer()
            angles = turned + yaw
            if self.training:
                angles = angles + torch.randn_like(angles) * AXIS_NOISE
        maps = top_down(view, heights, K, owner, poses.centres, angles, poses.side, CROP)
        assert self.part_face is not None
        faces, *_ = self.look(maps, self.part_face)
        return dataclasses.replace(poses, faces=faces, face_yaw=yaw)

    def refine(
        self, poses: Poses, view: Scene, heights: Tensor, K: Tensor, owner: Tensor, turned: Tensor
    ) -> Poses:
        """A third look: a close-up of `refine_side` metres centred on the table under the
        attach point of the second look's top class, turned onto that class's heading, whose
        answer is the point again as an offset from that centre. The second look finds the end
        from the whole part; the close-up sees the cut face it ends in at finer cells."""
        tables = view.tables
        with torch.no_grad():
            _, face, end, yaw = poses.answer()
            point = poses.points(face, end, yaw)
            normal = tables.normal[owner]
            lift = ((point - tables.origin[owner]) * normal).sum(-1, keepdim=True)
            centres = point - lift * normal
            angles = turned + yaw
            if self.training:  # the second look's point is a few centimetres off at test time
                shift = torch.randn(len(owner), 2, 1, device=point.device, dtype=point.dtype)
                centres = centres + (tables.frames[owner][..., :2] @ shift)[..., 0] * REFINE_NOISE
                angles = angles + torch.randn_like(angles) * AXIS_NOISE
        maps = top_down(view, heights, K, owner, centres, angles, self.refine_side, CROP)
        assert self.part_refine is not None
        local, *_ = self.look(maps, self.part_refine)
        frames = tables.frames[owner] @ rot_z(angles)
        refined = centres + (frames @ (local * self.refine_side)[..., None])[..., 0]
        return dataclasses.replace(
            poses,
            refine_local=local,
            refine_frames=frames,
            refine_centres=centres,
            refined=refined,
            refine_side=self.refine_side,
        )

    def forward(
        self,
        tool_images: Tensor,
        part_images: Tensor,
        tool_boxes: list[Tensor],
        part_boxes: list[Tensor],
        views: Views | None,
        seen: tuple[Scene, Scene] | None = None,
    ) -> ObjectGeometry:
        """`seen`: the images' (tool, parts) `scenes`, when the caller has them already."""
        if views is None:
            raise ValueError(
                "the table-frame geometry branch needs the camera (views): "
                "pass the sample's camera to predict()"
            )
        tool_scene, part_scene = seen or scenes(tool_images, part_images, views, self.depth_scale)
        parts = self.read(
            (self.part_axis, self.part_net),
            part_scene,
            views.parts_K,
            part_boxes,
            self.part_side,
            self.cells,
            True,
            self.part_points,
        )
        tool = self.read_tool(tool_scene, views.tool_K, tool_boxes)
        part_rotations, face, end, yaw = parts.answer()
        point = parts.points(face, end, yaw) if parts.refined is None else parts.refined
        if self.ends:
            parts, tool = with_ends(parts, tool, part_scene, part_boxes, point)
        uv = project(point, parts.K)
        side_px = parts.K[:, 0, 0] * parts.side / parts.centres[:, 2].clamp(min=1e-3)
        return ObjectGeometry(
            part_rotations,
            uv,
            side_px,
            tool.answer()[0],
            part_poses=parts,
            tool_poses=tool,
            part_xyz=point,
        )


def with_ends(
    parts: Poses, tool: Poses, scene: Scene, boxes: list[Tensor], points: Tensor
) -> tuple[Poses, Poses]:
    """The parts' sizes with their `end_sizes` at `points` (their attach points) appended, and
    the tool's with as many zeros: the size term reads parts and tool alike."""
    assert parts.sizes is not None and tool.sizes is not None
    ends = end_sizes(scene, torch.cat(boxes), box_owners(boxes), points, parts.frames)
    pad = tool.sizes.new_zeros(len(tool.sizes), END_DIM)
    return (
        dataclasses.replace(parts, sizes=torch.cat([parts.sizes, ends], 1)),
        dataclasses.replace(tool, sizes=torch.cat([tool.sizes, pad], 1)),
    )


def axis_costs(poses: Poses, labels: Tensor) -> Tensor:
    """(N, E, 3, 3) camera-frame label rotations -> (N, E) L1 of the first look's doubled
    heading to each label's."""
    assert poses.axis is not None and poses.axis_frames is not None
    _, yaw, _ = decompose(poses.axis_frames.transpose(-1, -2)[:, None] @ labels)
    target = torch.stack([(2 * yaw).cos(), (2 * yaw).sin()], -1)
    return (poses.axis[:, None] - target).abs().mean(-1)


def pose_costs(poses: Poses, labels: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(N, E, 3, 3) camera-frame label rotations -> per (object, label) the rotation cost
    (the first look's heading L1, the second's class cross-entropy + heading L1 + tilt L1), the
    label's (face, end) classes and its heading in the second look's frame."""
    t = poses.frames.transpose(-1, -2)[:, None] @ labels
    face, yaw, tilt = decompose(t)
    rows = torch.arange(len(t), device=t.device)[:, None]
    doubled = poses.doubled[rows, face]  # (N, E, 2)
    end = end_of(yaw, axis_angle(doubled.detach()))
    log_p = F.log_softmax(poses.logits.flatten(1), -1)  # (N, 12)
    ce = -log_p.gather(1, face * ENDS + end)
    heading = (doubled - torch.stack([(2 * yaw).cos(), (2 * yaw).sin()], -1)).abs().mean(-1)
    tilt_cost = (poses.tilt[rows, face] - tilt).abs().mean(-1)
    cost = ce + heading + tilt_cost
    if poses.axis is not None:
        cost = cost + axis_costs(poses, labels)
    return cost, face, end, yaw


def table_losses(
    objects: ObjectGeometry,
    obj_q_matrices: Tensor,
    obj_xyz: Tensor,
    obj_valid: Tensor,
    tool_labels: Tensor,
    tool_valid: Tensor,
    attach_weight: float,
) -> tuple[Tensor, Tensor]:
    """(attach, rotation) losses of the table-frame branch, each object at its nearest
    equivalent label (rotation and attach point jointly).

    obj_q_matrices (N, E, 3, 3), obj_xyz (N, E, 3), obj_valid (N, E): every part's equivalents,
    camera frame; tool_labels (B, G, 3, 3), tool_valid (B, G): the tool's."""
    parts, tool = objects.part_poses, objects.tool_poses
    if parts is None or tool is None or parts.attach is None:
        raise ValueError("table_losses needs the table-frame branch's answers")
    tool_cost, *_ = pose_costs(tool, tool_labels)
    tool_loss = tool_cost.masked_fill(~tool_valid, torch.inf).min(-1).values.mean()
    has = obj_valid.any(-1)
    if not bool(has.any()):  # no part with a label: keep the part outputs in the graph for DDP
        zero = (parts.logits.sum() + parts.doubled.sum() + parts.tilt.sum()) * 0.0
        if parts.refine_local is not None:
            zero = zero + parts.refine_local.sum() * 0.0
        if parts.faces is not None:
            zero = zero + parts.faces.sum() * 0.0
        return zero + parts.attach.sum() * 0.0, tool_loss + zero
    sub = parts.subset(has)
    rot_cost, face, end, yaw = pose_costs(sub, obj_q_matrices[has])
    assert sub.attach is not None
    offset = (obj_xyz[has] - sub.centres[:, None])[..., None]  # (n, E, 3, 1) camera frame
    local = sub.frames.transpose(-1, -2)[:, None] @ offset
    if not sub.attach_in_crop:  # in the crop frame turned by the label's heading
        local = rot_z(yaw).transpose(-1, -2) @ local
    local = local[..., 0] / sub.side
    rows = torch.arange(len(face), device=face.device)[:, None]
    attach_cost = (sub.attach[rows, face, end] - local).abs().mean(-1)
    with torch.no_grad():
        pick = (
            (rot_cost + attach_weight * attach_cost)
            .masked_fill(~obj_valid[has], torch.inf)
            .argmin(-1)
        )
    rows = rows[:, 0]
    attach = attach_cost[rows, pick].mean()
    if sub.refine_local is not None:
        attach = attach + refine_loss(sub, obj_xyz[has], obj_valid[has])
    rotation = rot_cost[rows, pick].mean() + tool_loss
    if sub.faces is not None:
        rotation = rotation + face_loss(sub, obj_q_matrices[has][rows, pick])
    return attach, rotation


def refine_loss(parts: Poses, labels: Tensor, valid: Tensor) -> Tensor:
    """The close-up's L1 in its sides to the nearest of each part's (n, E, 3) camera-frame
    equivalent attach points, over the parts whose label lies inside their close-up: where
    the second look took the wrong end there is nothing near to learn from."""
    assert parts.refine_local is not None and parts.refine_frames is not None
    assert parts.refine_centres is not None
    offset = (labels - parts.refine_centres[:, None])[..., None]
    target = (parts.refine_frames.transpose(-1, -2)[:, None] @ offset)[..., 0] / parts.refine_side
    inside = valid & (target[..., :2].abs() < 0.5).all(-1)
    cost = (parts.refine_local[:, None] - target).abs().mean(-1).masked_fill(~inside, torch.inf)
    cost = cost.min(-1).values
    near = cost.isfinite()
    return torch.where(near, cost, torch.zeros_like(cost)).sum() / near.sum().clamp(min=1)


def face_loss(parts: Poses, labels: Tensor) -> Tensor:
    """The face look's cross-entropy to the face of each part's (n, 3, 3) label, the equivalent
    that the rest of the loss trains the second look's heading and tilt towards (so that the
    face it picks comes with a trained heading), over the parts whose label's x axis points the
    way the face look's crop was turned (within 90 degrees): where the end was wrong, no face
    is asked."""
    assert parts.faces is not None and parts.face_yaw is not None
    face, yaw, _ = decompose(parts.frames.transpose(-1, -2) @ labels)
    asked = torch.cos(yaw - parts.face_yaw) > 0
    ce = F.cross_entropy(parts.faces, face, reduction="none")
    return torch.where(asked, ce, torch.zeros_like(ce)).sum() / asked.sum().clamp(min=1)
