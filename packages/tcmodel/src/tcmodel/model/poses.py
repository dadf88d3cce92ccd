"""A resting object's rotation in the table frame, as the few things a picture of it can tell.

T (table_from_object) = Tilt(w) Rz(yaw) Rest[c]:

- `c`, which of the object's six signed axes points most nearly up (a class: which face it lies
  on, the roll and tilt in quarter turns);
- `yaw`, its heading about the table's normal: predicted modulo a half turn as (cos 2 yaw,
  sin 2 yaw), which is smooth and unambiguous for a long part, and *which end* is which as a
  second class relative to that predicted axis (the cut end of a handle);
- `w`, where that up axis really points (a small tilt, e.g. a part propped on its head), as its
  two table-plane components.

Classes are what a network does well when a picture allows a few answers; regressing one
rotation instead averages them into one that is none.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .rotations import rot_z

CLASSES = 6  # the signed axes +x, -x, +y, -y, +z, -z
ENDS = 2


def _rest() -> Tensor:
    """(6, 3, 3): Rest[c] turns the object's axis c onto the table's z axis, and its x axis (the
    tool's long axis: a handle's length) onto the table's x axis where x is not the one up, so
    that the heading is the x axis's whenever it lies flat, whichever face is down."""
    out = []
    for c in range(CLASSES):
        i, sign = c // 2, 1.0 - 2.0 * (c % 2)
        up = torch.zeros(3)
        up[i] = sign
        first = torch.zeros(3)
        first[1 if i == 0 else 0] = 1.0
        out.append(torch.stack([first, torch.linalg.cross(up, first), up]))
    return torch.stack(out)


REST = _rest()


def tilt_matrix(w: Tensor) -> Tensor:
    """(..., 3) unit vectors within 90 degrees of z -> (..., 3, 3) the least rotation taking z
    onto each (Rodrigues about z x w)."""
    k = torch.stack([-w[..., 1], w[..., 0], torch.zeros_like(w[..., 0])], -1)
    zero = torch.zeros_like(k[..., 0])
    kx = torch.stack(
        [zero, -k[..., 2], k[..., 1], k[..., 2], zero, -k[..., 0], -k[..., 1], k[..., 0], zero],
        -1,
    ).view(*k.shape[:-1], 3, 3)
    eye = torch.eye(3, device=w.device, dtype=w.dtype).expand_as(kx)
    return eye + kx + kx @ kx / (1 + w[..., 2]).clamp(min=1e-6)[..., None, None]


def decompose(t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(..., 3, 3) table_from_object -> (class (...) long, yaw (...) radians, tilt (..., 2))."""
    up = t[..., 2, :]  # the table's normal in the object's frame
    c = torch.cat([up, -up], -1).argmax(-1)  # index into [+x, +y, +z, -x, -y, -z]
    axis, negative = c % 3, c // 3
    c = 2 * axis + negative
    rest = REST.to(t)[c]
    w = (t @ rest[..., 2, :, None])[..., 0]  # where the object's up axis points
    y = tilt_matrix(w).transpose(-1, -2) @ t @ rest.transpose(-1, -2)
    return c, torch.atan2(y[..., 1, 0], y[..., 0, 0]), w[..., :2]


def compose(c: Tensor, yaw: Tensor, tilt: Tensor) -> Tensor:
    """Inverse of `decompose`; a tilt longer than 1 is shortened to a right angle."""
    tilt = tilt * (1 / tilt.norm(dim=-1, keepdim=True).clamp(min=1.0))
    z = (1 - (tilt**2).sum(-1)).clamp(min=0).sqrt()
    w = torch.cat([tilt, z[..., None]], -1)
    return tilt_matrix(w) @ rot_z(yaw) @ REST.to(tilt)[c]


def axis_angle(doubled: Tensor) -> Tensor:
    """(..., 2) (cos 2a, sin 2a), any length -> a in (-90, 90] degrees, as radians."""
    return torch.atan2(doubled[..., 1], doubled[..., 0]) / 2


def end_of(yaw: Tensor, axis: Tensor) -> Tensor:
    """Which end: 0 where the heading `yaw` lies along the axis angle `axis`, 1 against it."""
    return (torch.cos(yaw - axis) < 0).long()


def yaw_of(axis: Tensor, end: Tensor) -> Tensor:
    return axis + math.pi * end.to(axis)
