"""The geometry branch: each object's rotation and attach point from a crop of its depth.

The pair heads read one globally pooled vector per pair, which keeps no heading; what tells a
part's axis and which end is its cut is the layout of its depth. So every object (each candidate
part and the tool) gets a square crop of the prepared depth (height above the table) of a fixed
side about its box centre, resampled to `CROP` x `CROP`, and a small CNN that keeps the layout
(strided convolutions, then a flatten, no global pool) reads it:

- a part: its rotation R_k (camera frame, 6D output) and its attach point (an offset from the
  crop centre in units of the crop side);
- the tool: its rotation R_tool.

A part's labels do not depend on its pair (tcgen puts a part's origin at its attach point, and
a pair's rotation label is R_tool R_k^T), so the pair outputs are assembled from the objects':
attach_uv = [uv_i, uv_j], quaternions = [R_tool R_i^T, R_tool R_j^T]. Tool and part crops both
reach every pair's geometry this way.

While training, each crop is turned by a random angle in the image plane and the prediction
turned back (the scene turned about the camera's z axis by the same angle, `rot_z`), so the
labels stay as they are and the network sees every heading of every part.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..config import ModelConfig
from .pairs import pair_rows
from .rotations import matrix_to_quaternion, rot_z, rotation_from_6d
from .table import box_owners
from .trunk import norm_layer

if TYPE_CHECKING:
    from .table_geometry import Poses

CROP = 48  # samples per side of every crop


@dataclass
class ObjectGeometry:
    """Per-object outputs of the geometry branch, in input pixels and the camera frame."""

    part_rotations: Tensor  # (N, 3, 3) R_k of every candidate part, samples concatenated
    part_uv: Tensor  # (N, 2) attach point pixel (u, v), pixel centres at integers
    part_side: float | Tensor  # crop side in input pixels (or (N,) per part): the attach unit
    tool_rotations: Tensor  # (B, 3, 3) R_tool
    part_hypotheses: Hypotheses | None = None  # every answer, for the losses
    tool_hypotheses: Hypotheses | None = None
    part_poses: Poses | None = None  # the table-frame branch's answers, for its losses
    tool_poses: Poses | None = None
    # (N, 3) camera-frame attach points, where the branch knows them in 3D (the table frame's)
    part_xyz: Tensor | None = None


def crops(images: Tensor, boxes: list[Tensor], side: float, angles: Tensor | None) -> Tensor:
    """(B, 1, h, w) images, per-image (n, 4) boxes -> (sum n, 1, CROP, CROP) squares of `side`
    input pixels about the box centres, each turned by its angle (radians, u towards v) when
    given: output offset o samples the image at centre + Rot(angle) o. Outside reads 0 (table
    level)."""
    h, w = images.shape[-2:]
    owner = box_owners(boxes)
    b = torch.cat(boxes)
    c = (b[:, :2] + b[:, 2:]) / 2  # continuous coordinates: pixel i spans [i, i + 1)
    if angles is None:
        angles = c.new_zeros(len(c))
    cos, sin = angles.cos(), angles.sin()
    half = side / 2
    theta = torch.stack(
        [
            torch.stack([cos * half * 2 / w, -sin * half * 2 / w, c[:, 0] * 2 / w - 1], -1),
            torch.stack([sin * half * 2 / h, cos * half * 2 / h, c[:, 1] * 2 / h - 1], -1),
        ],
        1,
    )
    grid = F.affine_grid(theta, [len(b), 1, CROP, CROP], align_corners=False)
    x = F.grid_sample(
        images[owner], grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )
    return level(x)


TABLE_BAND = 0.1  # input units (5 mm at depth_scale 0.05): a pixel this near the plane is table


@torch.no_grad()
def level(x: Tensor) -> Tensor:
    """(N, 1, S, S) crops less the table's plane under each: the input is height above the
    image's median depth, which under a tilted camera is a ramp across the table steeper than
    a part is tall, so each crop's own table is fitted (least squares on its border, then again
    on every pixel within TABLE_BAND of that plane) and taken off."""
    n, _, s, _ = x.shape
    t = torch.linspace(-1, 1, s, device=x.device, dtype=x.dtype)
    v, u = torch.meshgrid(t, t, indexing="ij")
    a = torch.stack([u.flatten(), v.flatten(), torch.ones_like(u).flatten()], -1)  # (S*S, 3)
    z = x.flatten(1)  # (N, S*S)
    border = torch.zeros(s, s, dtype=torch.bool, device=x.device)
    border[:3], border[-3:], border[:, :3], border[:, -3:] = True, True, True, True
    w = border.flatten().to(x.dtype).expand(n, -1)
    for _ in range(2):
        lhs = torch.einsum("nk,ki,kj->nij", w, a, a) + 1e-4 * torch.eye(3, device=x.device)
        rhs = torch.einsum("nk,ki,nk->ni", w, a, z)
        plane = torch.linalg.solve(lhs, rhs[..., None])[..., 0]  # (N, 3)
        residual = z - plane @ a.T
        w = (residual.abs() < TABLE_BAND).to(x.dtype)
    return residual.view(n, 1, s, s)


class CropNet(nn.Module):
    """(N, channels, cells, cells) crop -> (N, out) through strided convolutions to 6x6 and a
    flatten: where in the crop a feature lies stays in the vector. `cells` is 48 times a power
    of two; each doubling adds a stride-2 convolution in front, so a finer crop costs a little
    more and ends in the same 6x6 layout."""

    def __init__(
        self,
        out: int,
        norm: str,
        width: int = 32,
        hidden: int = 256,
        channels: int = 1,
        cells: int = CROP,
    ) -> None:
        super().__init__()
        n = norm_layer(norm)
        doublings = math.log2(cells / CROP)
        if doublings < 0 or doublings != int(doublings):
            raise ValueError(f"cells must be {CROP} times a power of two, not {cells}")

        def block(cin: int, cout: int, stride: int) -> list[nn.Module]:
            return [nn.Conv2d(cin, cout, 3, stride, 1, bias=False), n(cout), nn.ReLU(inplace=True)]

        stem = block(channels, width, 1)
        if doublings:  # a narrow full-resolution layer, then down to 48 cells
            stem = block(channels, width // 2, 1) + block(width // 2, width, 2)
            for _ in range(int(doublings) - 1):
                stem += block(width, width, 2)
        self.fine_level = len(stem) + 2  # the 24x24 features' ReLU
        self.features = nn.Sequential(
            *stem,
            *block(width, width, 2),  # 24
            *block(width, 2 * width, 2),  # 12
            *block(2 * width, 2 * width, 2),  # 6
            nn.Conv2d(2 * width, 16, 1),
        )
        self.mlp = nn.Sequential(
            nn.Flatten(),
            nn.Linear(16 * 6 * 6, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, out),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.mlp(self.features(x))

    def embed(self, x: Tensor) -> tuple[Tensor, Tensor, tuple[Tensor, Tensor]]:
        """(output, the hidden vector before the last layer, the (24x24, 6x6) feature maps):
        what the crop looks like and where, for other heads to read."""
        fine = coarse = x
        last = len(self.features) - 2  # the 6x6 features' ReLU
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i == self.fine_level:
                fine = x
            elif i == last:
                coarse = x
        hidden = self.mlp[:-1](x)
        return self.mlp[-1](hidden), hidden, (fine, coarse)


HYPOTHESES = 4  # per object: a part's heading, end and roll are ambiguous at a glance


def initial_6d(k: int) -> list[float]:
    """Hypothesis k starts at a turn of k quarter turns about the camera's z axis, so the
    hypotheses start apart and each can take a mode of the labels."""
    a = k * math.pi / 2
    return [math.cos(a), math.sin(a), 0.0, -math.sin(a), math.cos(a), 0.0]


@dataclass
class Hypotheses:
    """(N, K, 3, 3) rotations, (N, K, 2) attach pixels (parts only) and (N, K) logits of which
    hypothesis is right; the model's answer is the top-logit one."""

    rotations: Tensor
    uv: Tensor | None
    logits: Tensor

    def best(self) -> Tensor:
        return self.logits.argmax(-1)


class GeometryBranch(nn.Module):
    """Depth crops of the parts and the tool -> `ObjectGeometry`; `assemble` makes pair outputs.

    Each object gets `HYPOTHESES` answers and a score for each (multiple-hypothesis prediction,
    trained winner-takes-all: the losses train the hypothesis nearest the label and teach the
    scores to pick it). One regressed answer averages the modes of an ambiguous part (a rod
    that may point either way) into a rotation that is neither."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.part_side = cfg.geometry_part * cfg.scale
        self.tool_side = cfg.geometry_tool * cfg.scale
        k = HYPOTHESES
        self.part_net = CropNet(k * 8 + k, cfg.norm)  # per hypothesis 6D rotation, offset (2)
        self.tool_net = CropNet(k * 6 + k, cfg.norm)
        for net, width in ((self.part_net, 8), (self.tool_net, 6)):
            last = net.mlp[-1]  # start at the centre, the hypotheses at four headings
            with torch.no_grad():
                last.weight.mul_(0.01)
                last.bias.zero_()
                bias = last.bias[: k * width].view(k, width)
                for h in range(k):
                    bias[h, :6] = torch.tensor(initial_6d(h))

    def turns(self, n: int, like: Tensor) -> Tensor | None:
        """Random in-plane angles for n crops while training, none at evaluation."""
        if not self.training:
            return None
        return torch.rand(n, device=like.device, dtype=like.dtype) * (2 * math.pi)

    def read(
        self, net: CropNet, images: Tensor, boxes: list[Tensor], side: float, attach: bool
    ) -> Hypotheses:
        """One kind of object's crops through its net; while training each crop is turned and
        the answers turned back (the net saw the scene turned by -angle about the camera's z)."""
        b = torch.cat(boxes)
        a = self.turns(len(b), b)
        width = 8 if attach else 6
        out = net(crops(images, boxes, side, a))
        k = HYPOTHESES
        hyp, logits = out[:, : k * width].view(-1, k, width), out[:, k * width :]
        r = rotation_from_6d(hyp[..., :6])
        offset = hyp[..., 6:] if attach else None
        if a is not None:
            r = rot_z(a)[:, None] @ r
            if offset is not None:
                cos, sin = a.cos()[:, None], a.sin()[:, None]
                offset = torch.stack(
                    [
                        cos * offset[..., 0] - sin * offset[..., 1],
                        sin * offset[..., 0] + cos * offset[..., 1],
                    ],
                    -1,
                )
        uv = None
        if offset is not None:
            centre = (b[:, :2] + b[:, 2:]) / 2
            uv = centre[:, None] + offset * side - 0.5
        return Hypotheses(r, uv, logits)

    def forward(
        self,
        tool_images: Tensor,
        part_images: Tensor,
        tool_boxes: list[Tensor],
        part_boxes: list[Tensor],
    ) -> ObjectGeometry:
        parts = self.read(self.part_net, part_images, part_boxes, self.part_side, True)
        tool = self.read(self.tool_net, tool_images, tool_boxes, self.tool_side, False)
        assert parts.uv is not None
        rows = torch.arange(len(parts.logits), device=parts.logits.device)
        best = parts.best()
        return ObjectGeometry(
            parts.rotations[rows, best],
            parts.uv[rows, best],
            self.part_side,
            tool.rotations[torch.arange(len(tool.logits), device=best.device), tool.best()],
            parts,
            tool,
        )


def assemble(
    geometry: ObjectGeometry, pairs: Tensor, owner: Tensor, counts: list[int]
) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """Per-object outputs -> (attach_uv (P, 2, 2), attach_scale (P, 2, 2), quaternions (P, 2, 4),
    attach_xyz (P, 2, 3) or None) of the pairs: part m's attach point, and R_tool R_m^T as a
    unit quaternion."""
    index = pair_rows(pairs, owner, counts)
    uv = geometry.part_uv[index]
    r = geometry.tool_rotations[owner][:, None] @ geometry.part_rotations[index].transpose(-1, -2)
    side = geometry.part_side
    scale = (
        side[index][..., None].expand_as(uv)
        if isinstance(side, Tensor)
        else uv.new_full(uv.shape, side)
    )
    points = None if geometry.part_xyz is None else geometry.part_xyz[index]
    return uv, scale, matrix_to_quaternion(r), points
