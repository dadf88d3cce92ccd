"""Each object's size in metres along and across its heading, measured from its box's points.

Which two candidates rebuild the tool is mostly a question of sizes, and the candidates that
the pair choice takes in the target's place are most often parts of other tools (docs/model.md,
"The pairs' size term"). The shape vectors of the geometry branch
hold sizes only as well as its 6.7 mm (part) and 10.4 mm (tool) cells and a trained CNN allow;
the points of a box's pixels give them directly, to a pixel (2 to 4 mm on the table). The
fitness is a volumetric IoU, so the target's two parts together fill about the tool's volume,
which the extents give only as their product: the area and volume under the object's piece of
its height map give it directly.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .table import Scene

MIN_HEIGHT = 0.005  # m: a pixel higher than this above the table belongs to an object
LOW, HIGH = 0.05, 0.95  # quantiles that bound an extent, so a stray pixel does not set it
EXTENTS = 5  # object_sizes' numbers
SIZE_DIM = EXTENTS + 2  # and footprint's
END_NUMBERS = 3  # end_sizes' numbers at each of a part's two ends
END_DIM = 2 * END_NUMBERS
END_BAND = 0.015  # m: a pixel this near an end (its extent's quantile) counts towards it
MIN_END_PIXELS = 3
UNIT = 0.1  # m: sizes are given in decimetres, of the order of 1
AREA_UNIT, VOLUME_UNIT = UNIT**2, UNIT**3 / 10  # of the order of 1 for a tool's part


def raised_pixels(view: Scene, image: int, box: list[float]) -> tuple[tuple[slice, slice], Tensor]:
    """The window of `box` (input pixels, clipped to the image) in image `image`, and which of
    its pixels stand higher than `MIN_HEIGHT` above the table: what an object's sizes read."""
    h, w = view.heights.shape[-2:]
    rows = slice(max(0, math.floor(box[1])), min(h, math.ceil(box[3])))
    cols = slice(max(0, math.floor(box[0])), min(w, math.ceil(box[2])))
    return (rows, cols), view.heights[image][rows, cols] > MIN_HEIGHT


@torch.no_grad()
def object_sizes(
    view: Scene, boxes: Tensor, owner: Tensor, centres: Tensor, angles: Tensor
) -> Tensor:
    """(N, 4) boxes (input pixels) in images `owner` (N,), each with its table point `centres`
    (N, 3) and heading `angles` (N,) about the table's normal -> (N, EXTENTS) in decimetres:
    the extent along the heading and across it, the highest and the mean height, and how far
    along the heading the heights' centre of mass lies from the extent's middle (unsigned: the
    heading is known modulo a half turn). A box with no pixel above `MIN_HEIGHT` gets zeros."""
    tables, heights = view.tables, view.heights
    centred = ((centres - tables.origin[owner])[:, None] @ tables.frames[owner, :, :2])[:, 0]
    out = torch.zeros(len(boxes), EXTENTS, device=boxes.device, dtype=heights.dtype)
    q = torch.tensor([LOW, HIGH], device=boxes.device, dtype=heights.dtype)
    rows = zip(owner.tolist(), boxes.tolist(), angles.tolist(), strict=True)
    for k, (o, box, angle) in enumerate(rows):
        window, on = raised_pixels(view, o, box)
        if not bool(on.any()):
            continue
        xy = view.plane[o][window][on] - centred[k]
        z = heights[o][window][on]
        c, s = math.cos(angle), math.sin(angle)
        along, across = xy[:, 0] * c + xy[:, 1] * s, xy[:, 1] * c - xy[:, 0] * s
        lo, hi = torch.quantile(along, q)
        mass = (along * z).sum() / z.sum()
        out[k] = torch.stack(
            [
                hi - lo,
                torch.diff(torch.quantile(across, q))[0],
                torch.quantile(z, HIGH),
                z.mean(),
                (mass - (lo + hi) / 2).abs(),
            ]
        )
    return out / UNIT


@torch.no_grad()
def end_sizes(view: Scene, boxes: Tensor, owner: Tensor, points: Tensor, frames: Tensor) -> Tensor:
    """(N, 4) part boxes (input pixels) in images `owner` (N,), each with its attach point
    `points` (N, 3) and its crop's axes `frames` (N, 3, 3, camera_from_crop: x along the
    heading its crop was turned onto, z the table's normal) -> (N, END_DIM) in decimetres, for
    each end of the extent along x (its `LOW` and `HIGH` quantiles; the end nearer the attach
    point first), of the pixels within `END_BAND` of it either side: the width across x
    (between quantiles), the highest height (the `HIGH` quantile), and how far apart along x
    the end lies on the two halves of that width (a cut at a slant, or a crop a few degrees off
    the part's axis). Two parts of one cut meet at one cross-section, the cut face, which the
    whole part's sizes do not show; a part's far end says what it is like where it does not
    meet. Zeros for an end with fewer than `MIN_END_PIXELS` pixels."""
    heights = view.heights
    out = torch.zeros(len(boxes), END_DIM, device=boxes.device, dtype=heights.dtype)
    q = torch.tensor([LOW, HIGH], device=boxes.device, dtype=heights.dtype)
    for k, (o, box) in enumerate(zip(owner.tolist(), boxes.tolist(), strict=True)):
        window, on = raised_pixels(view, o, box)
        if not bool(on.any()):
            continue
        offset = view.xyz[o][window][on] - points[k]
        along, across = offset @ frames[k, :, 0], offset @ frames[k, :, 1]
        z = heights[o][window][on]
        ends, outward = torch.quantile(along, q), torch.tensor([-1.0, 1.0]).to(along)
        if ends[1].abs() < ends[0].abs():  # the attach point is at the high end
            ends, outward = ends.flip(0), outward.flip(0)
        for e, (end, sign) in enumerate(zip(ends, outward, strict=True)):
            near = (along - end).abs() < END_BAND
            if int(near.sum()) < MIN_END_PIXELS:
                continue
            out[k, END_NUMBERS * e : END_NUMBERS * (e + 1)] = end_section(
                along[near] * sign, across[near], z[near], q
            )
    return out / UNIT


def end_section(outward: Tensor, across: Tensor, z: Tensor, q: Tensor) -> Tensor:
    """One end's pixels (how far out along the heading, across it, height) -> its width, its
    highest height and its slant: how far apart the end lies on the two halves of the width."""
    side = across < across.median()
    slant = torch.zeros((), dtype=z.dtype, device=z.device)
    if int(side.sum()) >= 2 and int((~side).sum()) >= 2:
        tips = [torch.quantile(outward[half], HIGH) for half in (side, ~side)]
        slant = (tips[0] - tips[1]).abs()
    return torch.stack([torch.diff(torch.quantile(across, q))[0], torch.quantile(z, HIGH), slant])


def centre_piece(on: Tensor) -> Tensor:
    """(N, c, c) boolean cells -> the 4-connected piece of each that holds its on-cell nearest
    the centre (none where no cell is on): an object's map also shows its neighbours."""
    n, c, _ = on.shape
    offset = torch.arange(c, device=on.device) - (c - 1) / 2
    far = (offset[:, None] ** 2 + offset[None, :] ** 2).flatten()
    seed = torch.where(on.flatten(1), far, torch.inf).argmin(1)
    piece = torch.zeros_like(on).flatten(1)
    rows = torch.arange(n, device=on.device)
    piece[rows, seed] = on.flatten(1)[rows, seed]
    piece = piece.view_as(on)
    while True:
        grown = piece.clone()
        grown[:, 1:] |= piece[:, :-1]
        grown[:, :-1] |= piece[:, 1:]
        grown[:, :, 1:] |= piece[:, :, :-1]
        grown[:, :, :-1] |= piece[:, :, 1:]
        grown &= on
        if torch.equal(grown, piece):
            return piece
        piece = grown


@torch.no_grad()
def footprint(maps: Tensor, cell: float) -> Tensor:
    """(N, c, c) top-down height maps in metres with cells of `cell` m -> (N, 2): the area of
    the centre piece higher than `MIN_HEIGHT` in square decimetres and the volume under it in
    tenths of a cubic decimetre."""
    piece = centre_piece(maps > MIN_HEIGHT)
    area = piece.flatten(1).sum(1) * cell**2
    volume = (maps * piece).flatten(1).sum(1) * cell**2
    return torch.stack([area / AREA_UNIT, volume / VOLUME_UNIT], 1).to(maps.dtype)
