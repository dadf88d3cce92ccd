"""What the trunk reads (`ModelConfig.trunk_input`): heights above the table plane fitted to each
image, so that a thin part reads its own height anywhere on a tilted table, and depth holes
filled on that plane rather than at the image's median depth."""

from __future__ import annotations

import math

import pytest
import torch
from tcgen import GeneratorConfig
from tcgen.generate import generate_sample
from tcmodel.config import ConfigError, ModelConfig, model_config
from tcmodel.data import collate, encode, zoom, zoom_intrinsics
from tcmodel.model import TCGRCNN
from tcmodel.model.table import scene, scenes
from tcmodel.model.transform import above_table, normalise_depth, prepare_depth

K = torch.tensor([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])
SIZE = (320, 240)
TILT = math.radians(25.0)
BLOCKS = ((slice(30, 60), slice(40, 90)), (slice(180, 210), slice(230, 280)))  # far, near


def tilted_table(blocks=BLOCKS, height: float = 0.01) -> torch.Tensor:
    """(240, 320) depth in metres of a table 0.8 m away tilted about the camera's x axis, with
    blocks `height` tall (exactly: their tops are that far from the plane along its normal)."""
    v, u = torch.meshgrid(torch.arange(240.0), torch.arange(320.0), indexing="ij")
    n = torch.tensor([0.0, math.sin(TILT), -math.cos(TILT)], dtype=torch.float64)
    rays = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)], -1)
    along = -(rays.double() @ n)  # > 0: the plane faces the camera
    lift = torch.zeros_like(along)
    for block in blocks:
        lift[block] = height
    return ((0.8 * math.cos(TILT) - lift) / along).float()


def test_holes_are_filled_on_the_fitted_table_not_at_the_median():
    """A hole far from the median's depth would be a bump or a pit several centimetres deep in
    the heights above the table; filled on the plane it reads as bare table."""
    depth = tilted_table()
    bare = tilted_table(blocks=())
    holed = depth.clone()
    holes = (slice(0, 8), slice(300, 320)), (slice(232, 240), slice(0, 20)), (slice(100, 104),) * 2
    for hole in holes:
        holed[hole] = 0.0
    x, table = normalise_depth(holed, 0.05, holes_on_table=True)
    for hole in holes:
        expected = (table - bare[hole]) / 0.05
        assert torch.allclose(x[hole], expected, atol=0.5e-3 / 0.05)
    x, _ = normalise_depth(holed, 0.05)  # as before: holes at the median depth
    assert all(bool((x[hole] == 0).all()) for hole in holes)
    assert float(((table - bare[holes[0]]) / 0.05).abs().min()) > 1.0  # which is 5 cm off here


def test_a_block_reads_its_height_anywhere_on_a_tilted_table():
    """The same 1 cm block near and far reads 1 cm above the fitted table, the bare table 0;
    above the median depth (what the trunk read before) they differ by more than a block."""
    image, _, table = prepare_depth(tilted_table(), SIZE, 0.05, holes_on_table=True)
    seen = scene(image[None], K[None], torch.tensor([table]), 0.05)
    heights = above_table(seen, image[None], 0.05)[0, 0] * 0.05
    centres = [(b[0].start + 15, b[1].start + 25) for b in BLOCKS]
    for v, u in centres:
        assert float(heights[v, u]) == pytest.approx(0.01, abs=1e-3)
    assert float(heights[120:170, 100:200].abs().max()) < 1e-3
    median_relative = [float(image[0, v, u]) * 0.05 for v, u in centres]
    assert abs(median_relative[0] - median_relative[1]) > 0.02


def test_the_floor_beyond_the_table_stays_at_the_far_end():
    """Pixels beyond the table's edge, clipped 20 cm behind the median depth in the prepared
    depth, keep that clip in the heights rather than reading as a ramp above a tilted plane."""
    depth = tilted_table()
    depth[:, 300:] = 2.0  # the floor, more than a metre behind the table
    image, _, table = prepare_depth(depth, SIZE, 0.05, holes_on_table=True)
    assert bool((image[0, :, 305:] == -4.0).all())
    heights = above_table(
        scene(image[None], K[None], torch.tensor([table]), 0.05), image[None], 0.05
    )
    assert bool((heights[0, 0, :, 305:] == -4.0).all())
    assert float(heights[0, 0, 120:170, 100:200].abs().max()) < 1e-3 / 0.05


@pytest.fixture(scope="module")
def samples():
    config = GeneratorConfig(resolution=(160, 120))
    return [generate_sample(config, 13, i) for i in range(2)]


def trunk_input_of(model: TCGRCNN, batch) -> torch.Tensor:
    seen: list[torch.Tensor] = []
    handle = model.trunk.register_forward_hook(lambda _m, x, _y: seen.append(x[0]))
    with torch.no_grad():
        model.eval()(batch.tool, batch.parts, views=batch.views)
    handle.remove()
    return seen[0]


def test_the_trunk_reads_heights_above_the_table(samples):
    """A new model's trunk is fed the heights above each image's fitted table; a model from
    before reads the prepared depth as it always did, and without the camera there is no table."""
    cfg = model_config("tc-grcnn-sr", "tiny")
    assert cfg.trunk_input == "table" and cfg.holes_on_table
    batch = collate(
        [encode(s, cfg.input_size, cfg.depth_scale, holes_on_table=True) for s in samples]
    )
    fed = trunk_input_of(TCGRCNN(cfg), batch)
    tool, parts = scenes(batch.tool, batch.parts, batch.views, cfg.depth_scale)
    expected = torch.cat(
        [
            above_table(seen, images, cfg.depth_scale)
            for seen, images in ((tool, batch.tool), (parts, batch.parts))
        ]
    )
    torch.testing.assert_close(fed, expected)
    assert not torch.allclose(fed, torch.cat([batch.tool, batch.parts]), atol=1e-2)

    old = model_config("tc-grcnn-sr", "tiny", trunk_input="median")
    fed = trunk_input_of(TCGRCNN(old), batch)
    torch.testing.assert_close(fed, torch.cat([batch.tool, batch.parts]))
    with pytest.raises(ValueError, match="camera"):
        TCGRCNN(cfg).eval()(batch.tool, batch.parts)


def test_checkpoints_from_before_read_the_median_and_a_wrong_name_is_refused():
    old = model_config("tc-grcnn-sr", "small").to_dict()
    del old["trunk_input"]
    assert ModelConfig.from_dict(old).trunk_input == "median"
    assert not ModelConfig.from_dict(old).holes_on_table
    with pytest.raises(ConfigError, match="trunk_input 'plane'"):
        model_config("tc-grcnn-sr", "small", trunk_input="plane")


def test_training_refuses_data_prepared_for_another_input(samples, tmp_path):
    """Data with the holes at the median fed to a model whose trunk reads the table's heights
    would train it on bumps its evaluation never shows: refused, naming the setting."""
    from tcmodel.synthetic import memory_dataset
    from tcmodel.train import TrainArgs, TrainError, train

    cfg = model_config("tc-grcnn-sr", "tiny")
    ds = memory_dataset(samples, cfg.input_size, cfg.depth_scale, holes_on_table=False)
    args = TrainArgs(shards=None, out=tmp_path, preset="tiny", steps=1, progress=False)
    with pytest.raises(TrainError, match=r"holes_on_table is False, the model.s .* True"):
        train(args, dataset=ds)


def test_a_zoom_out_pads_on_the_fitted_table():
    """`--augment`'s zoom out leaves a border with no image: for a model reading heights above
    the table it is padded on the table plane (of the zoomed image, under its zoomed K), so the
    border reads as bare table (where the plane is not beyond the prepared depth's far clip, as
    the far table is not in any image); at the median's level, as before, centimetres off."""
    image, _, table = prepare_depth(tilted_table(), SIZE, 0.05, holes_on_table=True)
    k = zoom_intrinsics(K, 0.8, SIZE)
    on_table = zoom(image, 0.8, (table, 0.05))
    border = on_table[0] > -4.0
    border[30:210, 40:280] = False  # the zoomed image covers the middle 0.8 each way
    assert int(border.sum()) > 10_000

    def border_heights(zoomed: torch.Tensor) -> torch.Tensor:
        seen = scene(zoomed[None], k[None], torch.tensor([table]), 0.05)
        return (above_table(seen, zoomed[None], 0.05)[0, 0] * 0.05)[border]

    assert float(border_heights(on_table).abs().max()) < 2e-3
    assert float(border_heights(zoom(image, 0.8)).abs().max()) > 0.02
