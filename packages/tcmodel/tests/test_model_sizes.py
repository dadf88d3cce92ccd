"""The objects' sizes that the pairs' size term reads, on hand-made height images."""

from __future__ import annotations

import math

import pytest
import torch
from tcmodel.config import ConfigError, model_config
from tcmodel.model.rotations import rot_z
from tcmodel.model.sizes import (
    AREA_UNIT,
    END_DIM,
    END_NUMBERS,
    HIGH,
    LOW,
    SIZE_DIM,
    UNIT,
    VOLUME_UNIT,
    centre_piece,
    end_sizes,
    footprint,
    object_sizes,
)
from tcmodel.model.table import Scene, box_rays, points

K = torch.tensor([[200.0, 0.0, 127.5], [0.0, 200.0, 95.5], [0.0, 0.0, 1.0]])
PX = 200 / 0.8  # pixels per metre on a table 0.8 m below a camera looking straight down


def hammer(along_u: bool, slant: bool = False) -> tuple[Scene, torch.Tensor]:
    """A 12 x 2 cm handle 2 cm tall with a 2 x 4 cm head 4 cm tall at its +u (+v) end, on a
    table 0.8 m below the camera, and a box around it; with `slant` the handle's end is cut at
    45 degrees in the table's plane."""
    image = torch.zeros(1, 1, 192, 256)
    long, short = round(0.12 * PX), round(0.02 * PX)
    u0, v0 = 128 - long // 2, 96 - short // 2
    handle = (slice(v0, v0 + short), slice(u0, u0 + long))
    head = (slice(96 - short, 96 + short), slice(u0 + long - short, u0 + long))
    image[0, 0][handle] = 0.4  # heights in units of 5 cm
    image[0, 0][head] = 0.8
    if slant:
        for row in range(short):
            image[0, 0, v0 + row, u0 : u0 + row] = 0.0
    box = [u0 - 3.0, 96.0 - short - 3, u0 + long + 3.0, 96.0 + short + 3]
    if not along_u:
        image = image.transpose(-1, -2)[..., :192, :256].contiguous()
        image = torch.nn.functional.pad(image, (0, 256 - image.shape[-1], 0, 0))
        box = [box[1], box[0], box[3], box[2]]
    xyz = points(image, K[None], torch.tensor([0.8]), 0.05)
    return Scene.of(xyz), torch.tensor([box])


@pytest.mark.parametrize("along_u", [True, False])
def test_sizes_are_the_objects_extents_along_and_across_its_heading(along_u):
    """Along its heading the handle and head measure their length, across it the head's
    width; heights and the head's side of the mass come out; the camera's x is the table
    frame's x and its y the frame's -y (seen from above), so a part along v heads at -90 deg."""
    view, boxes = hammer(along_u)
    owner = torch.tensor([0])
    centre = view.tables.under(box_rays(boxes, K[None]), owner)
    heading = torch.tensor([0.0 if along_u else -math.pi / 2])
    sizes = object_sizes(view, boxes, owner, centre, heading)[0] * UNIT
    spread = HIGH - LOW  # of a uniform extent the quantiles keep this share
    assert float(sizes[0]) == pytest.approx(0.12 * spread, rel=0.1)
    assert 0.02 * spread < float(sizes[1]) < 0.04
    assert float(sizes[2]) == pytest.approx(0.04, abs=2e-3)
    assert 0.02 < float(sizes[3]) < 0.04
    assert float(sizes[4]) > 0.01  # the head end is heavier
    # turned the other way round, the same sizes: the heading is modulo a half turn
    back = object_sizes(view, boxes, owner, centre, heading + math.pi)[0] * UNIT
    torch.testing.assert_close(back, sizes, atol=1e-4, rtol=0)
    # a quarter turn off, the extents swap
    across = object_sizes(view, boxes, owner, centre, heading + math.pi / 2)[0] * UNIT
    assert float(across[0]) == pytest.approx(float(sizes[1]), rel=0.15)
    assert float(across[1]) == pytest.approx(float(sizes[0]), rel=0.1)


@pytest.mark.parametrize("at_head", [True, False])
def test_end_sizes_are_the_width_and_height_at_each_end_the_attach_end_first(at_head):
    """The hammer's head end is 4 cm wide and tall, its handle's end 2 cm, both cut square:
    whichever end the attach point is at comes first, and which way the heading points does not
    matter. The handle's end cut at 45 degrees lies further out on one side of its width."""
    view, boxes = hammer(True)
    owner = torch.tensor([0])
    centre = view.tables.under(box_rays(boxes, K[None]), owner)
    x_axis = view.tables.frames[0, :, 0]
    point = centre + x_axis * (0.06 if at_head else -0.06)
    head, handle = torch.tensor([0.04, 0.04]), torch.tensor([0.02, 0.02])
    want = torch.cat([head, handle] if at_head else [handle, head])
    spread = HIGH - LOW
    for turn in (0.0, math.pi):
        frames = view.tables.frames @ rot_z(torch.tensor([turn]))
        ends = end_sizes(view, boxes, owner, point, frames)[0] * UNIT
        assert ends.shape == (END_DIM,)
        widths, heights, slants = ends[0::3], ends[1::3], ends[2::3]
        torch.testing.assert_close(heights, want[1::2], atol=3e-3, rtol=0)
        # quantiles of a few pixel rows: a pixel is 4 mm here
        assert ((widths > want[0::2] * spread * 0.8) & (widths < want[0::2] * 1.1)).all()
        assert (slants < 0.005).all()
    slanted, _ = hammer(True, slant=True)
    ends = end_sizes(slanted, boxes, owner, point, view.tables.frames)[0] * UNIT
    handle_end = 3 if at_head else 0
    assert 0.005 < float(ends[handle_end + 2]) < 0.025  # about half the width at 45 degrees
    assert float(ends[3 - handle_end + 2]) < 0.005


def test_a_box_over_bare_table_has_no_size():
    view, _ = hammer(True)
    owner = torch.tensor([0])
    boxes = torch.tensor([[0.0, 0.0, 30.0, 30.0]])
    centre = view.tables.under(box_rays(boxes, K[None]), owner)
    assert object_sizes(view, boxes, owner, centre, torch.zeros(1)).abs().sum() == 0
    assert end_sizes(view, boxes, owner, centre, view.tables.frames).abs().sum() == 0


def test_the_footprint_is_the_centre_piece_of_the_map_alone():
    """An L of two 2 cm high bars at the map's centre and a neighbour that does not touch it: the
    area and volume are the L's, to the cell; a neighbour joined by a corner alone (not 4-
    connected) stays out; a map of bare table has none."""
    cell = 0.01
    maps = torch.zeros(3, 48, 48)
    maps[:, 20:24, 10:40] = 0.02  # a 4 x 30 cell bar through the centre
    maps[:, 24:34, 36:40] = 0.02  # and a 10 x 4 cell leg: an L of 160 cells
    maps[:, 40:46, 2:8] = 0.05  # a neighbour
    maps[1, 34, 40] = 0.05  # touching the leg's corner only
    maps[2] = 0.0
    area, volume = (footprint(maps, cell) * torch.tensor([AREA_UNIT, VOLUME_UNIT])).unbind(1)
    torch.testing.assert_close(area[:2], torch.full((2,), 160 * cell**2))
    torch.testing.assert_close(volume[:2], torch.full((2,), 160 * cell**2 * 0.02))
    assert float(area[2]) == 0 and float(volume[2]) == 0
    # the piece nearest the centre wins, wherever the other lies
    on = torch.zeros(1, 9, 9, dtype=torch.bool)
    on[0, 0, :] = on[0, 5, 3:6] = True
    assert centre_piece(on)[0].nonzero().tolist() == [[5, 3], [5, 4], [5, 5]]


def test_the_size_term_needs_the_table_frame_branch():
    with pytest.raises(ConfigError, match="pair_size"):
        model_config("tc-grcnn-sr", "tiny", geometry="crop", pair_shape=False, pair_size=True)


def test_the_fitness_loss_trains_the_size_term_and_old_configs_have_none(generated_samples):
    """With `pair_size` every pair's logit gains the term, which the fitness loss trains; a
    checkpoint's config from before it builds without it."""
    from tcmodel.config import ModelConfig
    from tcmodel.data import collate, encode
    from tcmodel.model.tcgrcnn import TCGRCNN

    assert model_config("tc-grcnn-sr", "tiny").pair_size  # on for new models
    torch.manual_seed(0)
    cfg = model_config("tc-grcnn-sr", "tiny", pair_size=True)
    model = TCGRCNN(cfg)
    batch = collate(
        [
            encode(s, cfg.input_size, cfg.depth_scale, holes_on_table=cfg.holes_on_table)
            for s in generated_samples[:2]
        ]
    )
    out = model(batch.tool, batch.parts, targets=batch.targets, views=batch.views)
    sizes = out.objects.part_poses.sizes
    assert sizes.shape == (sum(len(b) for b in out.part_boxes), SIZE_DIM)  # hard negatives too
    labelled = sum(len(t["part_boxes"]) for t in batch.targets)
    assert int((sizes[:, 0] > 0).sum()) >= labelled  # every labelled part has a length
    assert int((sizes[:, 5:] > 0).all(1).sum()) >= labelled  # and an area and a volume
    out.losses["fitness"].backward()
    assert float(model.pair_size.score[-1].weight.grad.abs().sum()) > 0
    old = cfg.to_dict()
    del old["pair_size"]
    assert not ModelConfig.from_dict(old).pair_size


def test_with_pair_ends_the_parts_sizes_end_in_their_end_sizes(generated_samples):
    """`pair_ends` lengthens every part's sizes by its end sizes and the tool's by zeros, which
    the size and family terms read; a config without the key builds without them."""
    from tcmodel.config import ModelConfig
    from tcmodel.data import collate, encode
    from tcmodel.model.tcgrcnn import TCGRCNN

    torch.manual_seed(0)
    cfg = model_config("tc-grcnn-sr", "tiny", pair_ends=True)
    model = TCGRCNN(cfg).eval()
    batch = collate(
        [
            encode(s, cfg.input_size, cfg.depth_scale, holes_on_table=cfg.holes_on_table)
            for s in generated_samples[:2]
        ]
    )
    boxes = [t["tool_box"] for t in batch.targets], [t["part_boxes"] for t in batch.targets]
    with torch.no_grad():
        out = model(batch.tool, batch.parts, boxes=boxes, views=batch.views)
    parts, tool = out.objects.part_poses.sizes, out.objects.tool_poses.sizes
    assert parts.shape == (sum(len(b) for b in boxes[1]), SIZE_DIM + END_DIM)
    # at 160x120 a pointed tip, or a thin blade, may show no width
    widths = parts[:, SIZE_DIM::END_NUMBERS] > 0  # of each end
    assert int(widths.any(1).sum()) >= len(parts) - 1 and float(widths.float().mean()) >= 0.75
    assert tool.shape == (2, SIZE_DIM + END_DIM) and tool[:, SIZE_DIM:].abs().sum() == 0
    assert model.pair_size.part[0].in_features == SIZE_DIM + END_DIM
    old = cfg.to_dict()
    del old["pair_ends"]
    assert not ModelConfig.from_dict(old).pair_ends
    with pytest.raises(ConfigError, match="pair_ends"):
        model_config("tc-grcnn-sr", "tiny", pair_size=False, pair_family=False, pair_ends=True)
