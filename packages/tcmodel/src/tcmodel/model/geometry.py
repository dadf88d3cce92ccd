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

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..config import ModelConfig
from .rotations import matrix_to_quaternion, rot_z, rotation_from_6d
from .trunk import norm_layer

CROP = 48  # samples per side of every crop


@dataclass
class ObjectGeometry:
    """Per-object outputs of the geometry branch, in input pixels and the camera frame."""

    part_rotations: Tensor  # (N, 3, 3) R_k of every candidate part, samples concatenated
    part_uv: Tensor  # (N, 2) attach point pixel (u, v), pixel centres at integers
    part_side: float  # crop side in input pixels: the unit of the attach regression
    tool_rotations: Tensor  # (B, 3, 3) R_tool


def crops(images: Tensor, boxes: list[Tensor], side: float, angles: Tensor | None) -> Tensor:
    """(B, 1, h, w) images, per-image (n, 4) boxes -> (sum n, 1, CROP, CROP) squares of `side`
    input pixels about the box centres, each turned by its angle (radians, u towards v) when
    given: output offset o samples the image at centre + Rot(angle) o. Outside reads 0 (table
    level)."""
    h, w = images.shape[-2:]
    owner = torch.cat(
        [
            torch.full((len(b),), k, dtype=torch.long, device=images.device)
            for k, b in enumerate(boxes)
        ]
    )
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
    return F.grid_sample(
        images[owner], grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )


class CropNet(nn.Module):
    """(N, 1, 48, 48) crop -> (N, out) through strided convolutions to 6x6 and a flatten: where
    in the crop a feature lies stays in the vector."""

    def __init__(self, out: int, norm: str, width: int = 32, hidden: int = 256) -> None:
        super().__init__()
        n = norm_layer(norm)

        def block(cin: int, cout: int, stride: int) -> list[nn.Module]:
            return [nn.Conv2d(cin, cout, 3, stride, 1, bias=False), n(cout), nn.ReLU(inplace=True)]

        self.features = nn.Sequential(
            *block(1, width, 1),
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


IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


class GeometryBranch(nn.Module):
    """Depth crops of the parts and the tool -> `ObjectGeometry`; `assemble` makes pair outputs."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.part_side = cfg.geometry_part * cfg.scale
        self.tool_side = cfg.geometry_tool * cfg.scale
        self.part_net = CropNet(8, cfg.norm)  # 6D rotation, attach offset (2)
        self.tool_net = CropNet(6, cfg.norm)
        for net in (self.part_net, self.tool_net):  # start at the identity and the centre
            last = net.mlp[-1]
            nn.init.zeros_(last.weight)
            with torch.no_grad():
                last.bias.zero_()
                last.bias[:6] = torch.tensor(IDENTITY_6D)

    def turns(self, n: int, like: Tensor) -> Tensor | None:
        """Random in-plane angles for n crops while training, none at evaluation."""
        if not self.training:
            return None
        return torch.rand(n, device=like.device, dtype=like.dtype) * (2 * math.pi)

    def forward(
        self,
        tool_images: Tensor,
        part_images: Tensor,
        tool_boxes: list[Tensor],
        part_boxes: list[Tensor],
    ) -> ObjectGeometry:
        parts_b = torch.cat(part_boxes)
        a = self.turns(len(parts_b), parts_b)
        out = self.part_net(crops(part_images, part_boxes, self.part_side, a))
        r, offset = rotation_from_6d(out[:, :6]), out[:, 6:]
        t = self.turns(len(tool_boxes), parts_b)
        r_tool = rotation_from_6d(self.tool_net(crops(tool_images, tool_boxes, self.tool_side, t)))
        if a is not None and t is not None:  # the net saw the scene turned by -angle: undo it
            r = rot_z(a) @ r
            cos, sin = a.cos(), a.sin()
            offset = torch.stack(
                [cos * offset[:, 0] - sin * offset[:, 1], sin * offset[:, 0] + cos * offset[:, 1]],
                -1,
            )
            r_tool = rot_z(t) @ r_tool
        centre = (parts_b[:, :2] + parts_b[:, 2:]) / 2
        return ObjectGeometry(r, centre + offset * self.part_side - 0.5, self.part_side, r_tool)


def assemble(
    geometry: ObjectGeometry, pairs: Tensor, owner: Tensor, counts: list[int]
) -> tuple[Tensor, Tensor, Tensor]:
    """Per-object outputs -> (attach_uv (P, 2, 2), attach_scale (P, 2, 2), quaternions (P, 2, 4))
    of the pairs: part m's attach point, and R_tool R_m^T as a unit quaternion."""
    first = torch.tensor([0, *counts], device=pairs.device).cumsum(0)[:-1]
    index = first[owner][:, None] + pairs  # (P, 2) rows of the concatenated parts
    uv = geometry.part_uv[index]
    r = geometry.tool_rotations[owner][:, None] @ geometry.part_rotations[index].transpose(-1, -2)
    scale = uv.new_full(uv.shape, geometry.part_side)
    return uv, scale, matrix_to_quaternion(r)
