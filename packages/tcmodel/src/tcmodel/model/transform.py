"""Depth maps in metres -> the model's normalised, fixed-size input, and pixels back again.

The table is the bulk of every depth map, so the per-image median of the valid depths is the table
level whatever the camera height; heights above it (in units of `depth_scale`) are the prepared
input, which the geometry branch turns back into metres, and what the trunk of models from before
`trunk_input="table"` sees (new models' trunks read `above_table`). Holes (depth 0) read as table
level rather than as a cliff: the median's, or (for those new models) the fitted plane's under
each hole. Sizes are kept as they are in the image (the resize is the same for every sample of a
camera), which SR RoIs rely on.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from tcgen.camera import depth_m
from torch import Tensor

from .table import PLANE_BANDS, Scene

INPUT_RANGE = (-4.0, 12.0)  # the prepared depth's heights, in units of depth_scale

FIT_STEP = 4  # every fourth pixel each way is plenty for three parameters, at native size


def inverse_depth_plane(depth_m: torch.Tensor, valid: torch.Tensor) -> torch.Tensor | None:
    """(H, W) depth in metres and where it reads -> (a, b, c) of the table plane's inverse depth
    a u + b v + c at pixel (u, v), None where too little reads to fit one. A plane's inverse
    depth is linear in the pixel whatever the camera's intrinsics; the refits keep the pixels
    within `PLANE_BANDS` of the last plane in depth (a little stricter than `table.fit_tables`'
    distance from it), which drops the objects on the table."""
    z = depth_m[::FIT_STEP, ::FIT_STEP].double()
    keep = valid[::FIT_STEP, ::FIT_STEP]
    v, u = torch.meshgrid(
        torch.arange(z.shape[0], dtype=z.dtype, device=z.device) * FIT_STEP,
        torch.arange(z.shape[1], dtype=z.dtype, device=z.device) * FIT_STEP,
        indexing="ij",
    )
    design = torch.stack([u[keep], v[keep], torch.ones_like(u[keep])], -1)
    z = z[keep]

    def fit(rows: Tensor) -> Tensor:
        return torch.linalg.lstsq(design[rows], (1.0 / z[rows])[:, None]).solution[:, 0]

    if len(z) < 3:
        return None
    coef = fit(torch.ones_like(z, dtype=torch.bool))
    for band in PLANE_BANDS:
        near = (z - 1.0 / (design @ coef).clamp(min=1e-6)).abs() < band
        if int(near.sum()) < 3:
            return coef
        coef = fit(near)
    return coef


def fill_holes_on_table(depth_m: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(H, W) depth with each hole at the depth of the fitted table under it (left at 0 where
    no table fits)."""
    coef = inverse_depth_plane(depth_m, valid)
    holes = (~valid).nonzero()
    if coef is None or len(holes) == 0:
        return depth_m
    inverse = holes.flip(-1).to(coef.dtype) @ coef[:2] + coef[2]
    filled = depth_m.clone()
    filled[holes[:, 0], holes[:, 1]] = (1.0 / inverse.clamp(min=1e-6)).to(depth_m.dtype)
    return filled


def normalise_depth(
    depth_m: torch.Tensor, depth_scale: float, holes_on_table: bool = False
) -> tuple[torch.Tensor, float]:
    """(H, W) depth in metres, 0 = no reading -> ((H, W) height above the table / depth_scale,
    the table's depth in metres: 0 when nothing reads). Holes read as the median depth, or with
    `holes_on_table` as the fitted table's depth under them."""
    valid = depth_m > 0
    if not bool(valid.any()):
        return torch.zeros_like(depth_m), 0.0
    table = depth_m[valid].median()
    if holes_on_table:
        depth_m = fill_holes_on_table(depth_m, valid)
        valid = depth_m > 0
    x = (table - depth_m) / depth_scale
    x = torch.where(valid, x, torch.zeros_like(x))
    return x.clamp_(*INPUT_RANGE), float(table)


def above_table(seen: Scene, images: Tensor, depth_scale: float) -> Tensor:
    """(B, 1, h, w) each pixel's height above its image's fitted table / depth_scale, in the
    prepared depth's range: what a trunk with `trunk_input="table"` reads, the same for a part
    anywhere on a tilted table. Pixels `images` (the prepared depth) clipped at its far end,
    the floor beyond the table's edge, stay there: set back at the clip's depth and measured
    from a tilted plane they would read as a raised ramp."""
    low, high = INPUT_RANGE
    heights = (seen.heights / depth_scale).clamp(low, high)[:, None]
    return torch.where(images <= low, torch.full_like(heights, low), heights)


def prepare_depth(
    depth: np.ndarray | torch.Tensor,
    input_size: tuple[int, int],
    depth_scale: float,
    holes_on_table: bool = False,
) -> tuple[torch.Tensor, tuple[float, float], float]:
    """Depth (uint16 millimetres or float metres, (H, W)) -> ((1, h, w) input, (sx, sy), the
    table's depth in metres).

    (sx, sy) multiply native pixel coordinates into input ones; `holes_on_table` as in
    `normalise_depth`.
    """
    if isinstance(depth, np.ndarray):
        if depth.ndim != 2:
            raise ValueError(f"a depth map is (H, W); got shape {depth.shape}")
        depth = torch.from_numpy(np.ascontiguousarray(depth_m(depth)))
    depth = depth.float()
    h0, w0 = depth.shape
    w, h = input_size
    x, table = normalise_depth(depth, depth_scale, holes_on_table)
    x = x[None, None]
    if (h0, w0) != (h, w):
        x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
    return x[0], (w / w0, h / h0), table


def scale_intrinsics(K: np.ndarray | torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """A camera's 3x3 K for its pixels scaled by (sx, sy) (`scale_points`' convention)."""
    k = torch.as_tensor(np.asarray(K, dtype=np.float32).reshape(3, 3)).clone()
    k[0, 0], k[0, 2] = k[0, 0] * sx, (k[0, 2] + 0.5) * sx - 0.5
    k[1, 1], k[1, 2] = k[1, 1] * sy, (k[1, 2] + 0.5) * sy - 0.5
    return k


def scale_boxes(boxes: torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """Boxes (..., 4) x1 y1 x2 y2 scaled by (sx, sy): edges scale, so x2 stays exclusive."""
    return boxes * boxes.new_tensor([sx, sy, sx, sy])


def scale_points(uv: torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """Pixel centres (..., 2) scaled by (sx, sy); centres sit half a pixel in from the edges."""
    return (uv + 0.5) * uv.new_tensor([sx, sy]) - 0.5
