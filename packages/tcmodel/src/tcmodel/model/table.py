"""The table under each image, fitted from its depth, and top-down height maps of the objects on it.

A part resting on a table has a few stable poses (which of its faces is down) and any heading
about the table's normal; seen through a tilted camera both are mixed into every axis of the
camera frame. So the geometry branch works in the *table frame*, fitted from the depth itself at
training and at test time alike (as `tcrobot.perception` does): z the plane's normal towards the
camera, x the camera's x axis laid onto the plane. Its crops are orthographic height maps of a
fixed side in metres about each object, made by dropping every pixel's back-projected point into
a grid on the table: the same part reads the same at any distance, tilt and resolution, and a
turn of the crop about its centre is exactly a turn of the scene about the table's normal.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property

import torch
import torch.nn.functional as F
from torch import Tensor

from .rotations import rot_z

PLANE_STEP = 2  # every second pixel each way is plenty for three plane parameters
PLANE_BANDS = (0.03, 0.01, 0.005)  # m: each refit keeps the points this near the last plane


@dataclass
class Views:
    """What turns the prepared images back into metres: each image's intrinsics at the model's
    input size (pixel centres at integers; the two differ once augmentation zooms one) and its
    table depth, the median of its valid depths (the prepared height x is back at depth
    d = table - x * depth_scale)."""

    tool_K: Tensor  # (B, 3, 3)
    parts_K: Tensor
    tool_table: Tensor  # (B,) metres
    parts_table: Tensor

    def to(self, device: torch.device | str) -> Views:
        return Views(*(getattr(self, f.name).to(device) for f in dataclasses.fields(self)))

    @classmethod
    def stack(cls, views: list[dict[str, Tensor]]) -> Views:
        """Per-sample dicts with this class's fields -> one batch."""
        return cls(
            **{f.name: torch.stack([v[f.name] for v in views]) for f in dataclasses.fields(cls)}
        )


def points(images: Tensor, K: Tensor, table: Tensor, depth_scale: float) -> Tensor:
    """(B, 1, h, w) prepared depth -> (B, h, w, 3) camera-frame points in metres."""
    h, w = images.shape[-2:]
    depth = table[:, None, None] - images[:, 0] * depth_scale
    v, u = torch.meshgrid(
        torch.arange(h, device=images.device, dtype=images.dtype),
        torch.arange(w, device=images.device, dtype=images.dtype),
        indexing="ij",
    )
    fx, fy = K[:, 0, 0, None, None], K[:, 1, 1, None, None]
    cx, cy = K[:, 0, 2, None, None], K[:, 1, 2, None, None]
    return torch.stack([(u - cx) / fx * depth, (v - cy) / fy * depth, depth], -1)


@dataclass
class Tables:
    """Per image: the table plane (unit normal towards the camera, a point on it) and the table
    frame's axes in the camera frame, `frames` = camera_from_table (columns x, y, z)."""

    normal: Tensor  # (B, 3)
    origin: Tensor  # (B, 3)
    frames: Tensor  # (B, 3, 3)

    def heights(self, xyz: Tensor) -> Tensor:
        """(B, ..., 3) camera-frame points -> (B, ...) metres above the table."""
        shape = (len(xyz),) + (1,) * (xyz.dim() - 2) + (3,)
        return ((xyz - self.origin.view(shape)) * self.normal.view(shape)).sum(-1)

    def under(self, rays: Tensor, owner: Tensor) -> Tensor:
        """(N, 3) camera rays of objects in images `owner` -> (N, 3) where each meets the
        table: the point a crop is centred on."""
        n, o = self.normal[owner], self.origin[owner]
        t = (o * n).sum(-1) / (rays * n).sum(-1).clamp(max=-1e-6)
        return rays * t[:, None]


def weighted_plane(p: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """(B, n, 3) points, (B, n) weights -> each batch's (centroid, unit normal towards the
    camera at the origin): the direction of least weighted spread."""
    origin = (w[..., None] * p).sum(1) / w.sum(1, keepdim=True).clamp(min=1.0)
    d = (p - origin[:, None]) * w[..., None].sqrt()
    normal = torch.linalg.eigh(d.transpose(1, 2) @ d)[1][..., 0]
    return origin, torch.where((normal * origin).sum(-1, keepdim=True) > 0, -normal, normal)


@torch.no_grad()
def fit_tables(xyz: Tensor) -> Tables:
    """(B, h, w, 3) points -> each image's table: least squares on every point, then again on
    those within each of `PLANE_BANDS` of the last plane (the table is the bulk of the view;
    the objects on it, a few centimetres tall, drop out by the second fit)."""
    p = xyz[:, ::PLANE_STEP, ::PLANE_STEP].reshape(len(xyz), -1, 3)
    origin, normal = weighted_plane(p, torch.ones(p.shape[:2], device=p.device, dtype=p.dtype))
    for band in PLANE_BANDS:
        near = ((p - origin[:, None]) * normal[:, None]).sum(-1).abs() < band
        origin, normal = weighted_plane(p, near.to(p.dtype))
    x = torch.zeros_like(normal)
    x[:, 0] = 1.0
    x = F.normalize(x - (x * normal).sum(-1, keepdim=True) * normal, dim=-1)
    frames = torch.stack([x, torch.cross(normal, x, dim=-1), normal], -1)
    return Tables(normal, origin, frames)


def box_owners(boxes: list[Tensor]) -> Tensor:
    """Per-image (n, 4) boxes -> (sum n,) the image each box belongs to."""
    return torch.cat(
        [torch.full((len(b),), k, dtype=torch.long, device=b.device) for k, b in enumerate(boxes)]
    )


@dataclass
class Scene:
    """One batch of images back in metres: every pixel's camera-frame point and the table, and
    (derived once, when first asked for) each point's place in the table's frame, which every
    crop of the image reads."""

    xyz: Tensor  # (B, h, w, 3)
    tables: Tables

    @classmethod
    @torch.no_grad()
    def of(cls, xyz: Tensor) -> Scene:
        """(B, h, w, 3) camera-frame points -> their scene, the table fitted to them."""
        return cls(xyz, fit_tables(xyz))

    @cached_property
    def plane(self) -> Tensor:
        """(B, h, w, 2) each point's (x, y) on the table, metres."""
        origin, frames = self.tables.origin, self.tables.frames
        with torch.no_grad():
            return (self.xyz - origin[:, None, None]) @ frames[:, None, :, :2]

    @cached_property
    def heights(self) -> Tensor:
        """(B, h, w) each point's height above the table, metres."""
        with torch.no_grad():
            return self.tables.heights(self.xyz)

    @cached_property
    def height_range(self) -> tuple[Tensor, Tensor]:
        """(B,) each image's lowest and (B,) highest point above the table."""
        flat = self.heights.flatten(1)
        return flat.amin(1), flat.amax(1)


def scene(images: Tensor, K: Tensor, table: Tensor, depth_scale: float) -> Scene:
    return Scene.of(points(images, K, table, depth_scale))


def scenes(tool: Tensor, parts: Tensor, views: Views, depth_scale: float) -> tuple[Scene, Scene]:
    """The tool images' and the parts images' scenes: the metric square RoIs and the table-frame
    geometry branch both read them, so a forward fits each table once."""
    return (
        scene(tool, views.tool_K, views.tool_table, depth_scale),
        scene(parts, views.parts_K, views.parts_table, depth_scale),
    )


@torch.no_grad()
def pixels_per_metre(scene: Scene, K: Tensor, boxes: list[Tensor]) -> list[Tensor]:
    """Per image, each box's pixels per metre at the depth of the table under its centre."""
    owner = box_owners(boxes)
    under = scene.tables.under(box_rays(torch.cat(boxes), K[owner]), owner)
    scale = K[owner, 0, 0] / under[:, 2].clamp(min=1e-3)
    return list(scale.split([len(b) for b in boxes]))


def box_rays(boxes: Tensor, K: Tensor) -> Tensor:
    """(N, 4) boxes (continuous pixel edges) and their images' (N, 3, 3) K -> (N, 3) rays
    through the box centres."""
    c = (boxes[:, :2] + boxes[:, 2:]) / 2 - 0.5
    u = (c[:, 0] - K[:, 0, 2]) / K[:, 0, 0]
    v = (c[:, 1] - K[:, 1, 2]) / K[:, 1, 1]
    return torch.stack([u, v, torch.ones_like(u)], -1)


NEAREST_Z = 1e-3  # m: `project` takes a point nearer the camera than this to be this near


def project(xyz: Tensor, K: Tensor) -> Tensor:
    """(N, ..., 3) camera-frame points, each row's (N, 3, 3) K -> (N, ..., 2) pixels."""
    K = K.view(len(K), *([1] * (xyz.dim() - 2)), 3, 3)
    z = xyz[..., 2].clamp(min=NEAREST_Z)
    return torch.stack(
        [
            K[..., 0, 0] * xyz[..., 0] / z + K[..., 0, 2],
            K[..., 1, 1] * xyz[..., 1] / z + K[..., 1, 2],
        ],
        -1,
    )


@torch.no_grad()
def crop_windows(
    view: Scene,
    K: Tensor,
    owner: Tensor,
    centres: Tensor,
    angles: Tensor,
    side: float,
) -> list[tuple[int, int, int, int]]:
    """Per crop, the pixel rows and columns (v0, v1, u0, u1) that can hold one of its points.

    A point lands in a crop only if it lies over the crop's square on the table, at a height
    between its image's lowest and highest; that region is a convex box in front of the camera,
    so every such pixel lies inside the bounds of the box's eight projected corners (the
    scene's points must be the back-projection through `K`, as `points` makes them). A box
    reaching behind the camera, or an image with a point that is not finite, gets the whole
    image."""
    xyz, tables = view.xyz, view.tables
    h, w = xyz.shape[1:3]
    frames = tables.frames[owner]
    lift = ((centres - tables.origin[owner]) * tables.normal[owner]).sum(-1)  # 0 on the table
    lowest, highest = view.height_range
    low, high = lowest[owner] - lift, highest[owner] - lift
    signs = torch.tensor(
        [[a, b] for a in (-1.0, 1.0) for b in (-1.0, 1.0)], device=xyz.device, dtype=xyz.dtype
    )
    square = (signs * side / 2) @ rot_z(angles)[:, :2, :2].transpose(1, 2)  # (N, 4, 2) on the table
    across = square @ frames[..., :2].transpose(1, 2)  # (N, 4, 3) camera frame
    normal = frames[..., 2][:, None]
    corners = centres[:, None] + torch.cat(
        [across + low[:, None, None] * normal, across + high[:, None, None] * normal], 1
    )
    uv = project(corners, K[owner])  # (N, 8, 2)
    lo, hi = uv.amin(1).floor() - 1, uv.amax(1).ceil() + 2
    bounds = torch.stack([lo[:, 1], hi[:, 1], lo[:, 0], hi[:, 0]], 1)  # v0, v1, u0, u1
    behind = ((corners[..., 2] <= NEAREST_Z).any(1) | ~bounds.isfinite().all(1)).tolist()
    limits = torch.tensor([h, h, w, w], device=bounds.device, dtype=bounds.dtype)
    bounds = bounds.nan_to_num(0.0, 0.0, 0.0).clamp(min=0).minimum(limits).long().tolist()
    whole = (0, h, 0, w)
    windows = [whole if back else tuple(b) for b, back in zip(bounds, behind, strict=True)]
    return windows


@torch.no_grad()
def top_down(
    view: Scene,
    heights: Tensor,
    K: Tensor,
    owner: Tensor,
    centres: Tensor,
    angles: Tensor,
    side: float,
    size: int,
) -> Tensor:
    """Orthographic height maps (N, 1, size, size) of `side` metres about each table point
    `centres` (N, 3) of image `owner` (camera `K`, (B, 3, 3)), turned by `angles` (N,) about the
    table's normal: cell (row i, column j) holds the highest point above table offset
    Rz(angle) (x_j, y_i). Every pixel that can reach the crop (`crop_windows`) is dropped into
    its cell; a cell no pixel reached (between sparse pixels) takes its neighbours' highest, then
    the table's 0. Heights are in the caller's units (`heights` (B, h, w), the scene's
    `heights` scaled)."""
    tables = view.tables
    windows = crop_windows(view, K, owner, centres, angles, side)
    # per crop an affine map of the points' table-plane (x, y) to its cells
    xs, ys = view.plane[..., 0], view.plane[..., 1]
    centred = ((centres - tables.origin[owner])[:, None] @ tables.frames[owner, :, :2])[:, 0]
    scale, cells = size / side, size * size
    # one cell more than the map's: the points that fall outside it are dropped there, which
    # costs less than selecting the inside ones (a boolean index is two passes and a copy)
    grid = torch.full((len(owner), cells + 1), -math.inf, device=xs.device, dtype=xs.dtype)
    for k, (o, (v0, v1, u0, u1), angle, (cx, cy)) in enumerate(
        zip(owner.tolist(), windows, angles.tolist(), centred.tolist(), strict=True)
    ):
        x, y = xs[o, v0:v1, u0:u1] - cx, ys[o, v0:v1, u0:u1] - cy
        c, s = math.cos(angle) * scale, math.sin(angle) * scale
        col = (x * c + y * s).add_(size / 2).floor_()  # the offset turned by -angle
        row = (y * c - x * s).add_(size / 2).floor_()
        inside = (col >= 0) & (col < size) & (row >= 0) & (row < size)
        cell = torch.where(inside, row * size + col, cells).long()
        grid[k].scatter_reduce_(0, cell.flatten(), heights[o, v0:v1, u0:u1].flatten(), "amax")
    grid = grid[:, :cells].reshape(-1, 1, size, size)
    filled = F.max_pool2d(grid, 3, 1, 1)
    grid = torch.where(grid.isinf(), filled, grid)
    return torch.where(grid.isinf(), torch.zeros_like(grid), grid)
