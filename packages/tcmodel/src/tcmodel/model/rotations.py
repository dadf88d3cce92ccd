"""Rotation conversions the geometry branch needs, batched in torch: the continuous 6D
representation (Zhou et al. 2019, "On the continuity of rotation representations"), matrices
and (x, y, z, w) quaternions, and the in-plane turn that a rotated crop stands for."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def rotation_from_6d(x: Tensor) -> Tensor:
    """(..., 6) -> (..., 3, 3): Gram-Schmidt of two 3-vectors, the matrix's first two columns.
    Unlike a quaternion or Euler angles it has no discontinuity for a network to straddle."""
    a, b = x[..., :3], x[..., 3:]
    c1 = F.normalize(a, dim=-1)
    c2 = F.normalize(b - (c1 * b).sum(-1, keepdim=True) * c1, dim=-1)
    return torch.stack([c1, c2, torch.cross(c1, c2, dim=-1)], dim=-1)


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """(..., 4) (x, y, z, w), any norm > 0 -> (..., 3, 3)."""
    x, y, z, w = F.normalize(q, dim=-1).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        -1,
    ).view(*q.shape[:-1], 3, 3)


def matrix_to_quaternion(r: Tensor) -> Tensor:
    """(..., 3, 3) rotations -> (..., 4) unit (x, y, z, w) with w >= 0.

    Shepperd's method: of the four ways to read the quaternion off the matrix, the one whose
    divisor (twice the largest of |x|, |y|, |z|, |w|) is largest, so none divides by ~0.
    """
    m = r.reshape(-1, 3, 3)
    r00, r11, r22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    candidates = torch.stack(
        [
            torch.stack(
                [
                    1 + r00 - r11 - r22,
                    m[:, 0, 1] + m[:, 1, 0],
                    m[:, 0, 2] + m[:, 2, 0],
                    m[:, 2, 1] - m[:, 1, 2],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[:, 0, 1] + m[:, 1, 0],
                    1 - r00 + r11 - r22,
                    m[:, 1, 2] + m[:, 2, 1],
                    m[:, 0, 2] - m[:, 2, 0],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[:, 0, 2] + m[:, 2, 0],
                    m[:, 1, 2] + m[:, 2, 1],
                    1 - r00 - r11 + r22,
                    m[:, 1, 0] - m[:, 0, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[:, 2, 1] - m[:, 1, 2],
                    m[:, 0, 2] - m[:, 2, 0],
                    m[:, 1, 0] - m[:, 0, 1],
                    1 + r00 + r11 + r22,
                ],
                -1,
            ),
        ],
        1,
    )  # (N, 4 ways, 4): way k is 4 q_k q
    k = torch.stack(
        [1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22, 1 + r00 + r11 + r22], -1
    ).argmax(-1)
    q = F.normalize(candidates[torch.arange(len(m), device=m.device), k], dim=-1)
    q = torch.where(q[:, 3:] < 0, -q, q)
    return q.view(*r.shape[:-2], 4)


def rot_z(angle: Tensor) -> Tensor:
    """(...,) angles -> (..., 3, 3) rotations about the camera's z axis (its optical axis).

    In OpenCV camera axes (x right, y down) a turn of an image crop by `angle` in pixel
    coordinates (u right, v down) is, about the crop's centre ray, this rotation of the scene.
    """
    c, s = angle.cos(), angle.sin()
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).view(*angle.shape, 3, 3)
