"""The model's contract: every variant builds, runs and trains at the tiny preset; the GGNN
treats pairs as a set; SR RoIs are squares of the paper's sides scaled to the input."""

from __future__ import annotations

import math

import pytest
import torch
from tcmodel.config import VARIANTS, ConfigError, ModelConfig, model_config
from tcmodel.data import collate, encode
from tcmodel.model import TCGRCNN
from tcmodel.model.ggnn import GGNN, NoRelation
from tcmodel.model.pairs import enumerate_pairs
from tcmodel.model.table import Views


def batch(samples, cfg, n=2):
    return collate(
        [
            encode(s, cfg.input_size, cfg.depth_scale, holes_on_table=cfg.holes_on_table)
            for s in samples[:n]
        ]
    )


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_shapes_and_gradients(variant, samples):
    cfg = model_config(variant, "tiny")
    model = TCGRCNN(cfg).train()
    b = batch(samples, cfg)
    out = model(b.tool, b.parts, b.targets, views=b.views)
    assert set(out.losses) == {
        "rpn_objectness",
        "rpn_box",
        "box_class",
        "box_reg",
        "fitness",
        "attach",
        "quaternion",
        "family",  # the pairs' family term, on for new models
    }
    loss = torch.stack(list(out.losses.values())).sum()
    assert torch.isfinite(loss)
    loss.backward()
    no_grad = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert not no_grad, f"parameters without gradient: {no_grad[:5]}"
    assert isinstance(model.relation, GGNN if variant.startswith("tc-grcnn") else NoRelation)

    model.eval()
    with torch.no_grad():
        out = model(b.tool, b.parts, views=b.views)
    for s in range(len(b)):
        o = out.sample(s)
        n = len(o["part_boxes"])
        assert 2 <= n <= cfg.max_parts
        assert o["pairs"].shape == (math.comb(n, 2), 2)
        assert o["attach_uv"].shape == (math.comb(n, 2), 2, 2)
        assert o["quaternions"].shape == (math.comb(n, 2), 2, 4)
        assert o["families"].shape == (1 + n, len(cfg.families))  # the tool's, then each part's
        assert torch.allclose(o["quaternions"].norm(dim=-1), torch.ones(1), atol=1e-5)
        assert float(o["scores"].sum()) == pytest.approx(1.0, abs=1e-5)
        assert o["tool_box"].shape == (1, 4)


@pytest.mark.parametrize("aggregate", ["sum", "mean"])
def test_ggnn_is_permutation_equivariant(aggregate):
    ggnn = GGNN(in_features=12, hidden=8, steps=5, aggregate=aggregate).eval()
    _, owner = enumerate_pairs([4, 3])  # 6 + 3 pairs in two samples
    phi = torch.randn(len(owner), 12)
    perm = torch.randperm(len(owner))
    with torch.no_grad():
        out = ggnn(phi, owner)
        permuted = ggnn(phi[perm], owner[perm])
    assert torch.allclose(permuted, out[perm], atol=1e-5)


def test_ggnn_pairs_hear_only_their_own_sample():
    ggnn = GGNN(in_features=6, hidden=8).eval()
    _, owner = enumerate_pairs([3, 3])
    phi = torch.randn(len(owner), 6)
    changed = phi.clone()
    changed[owner == 1] += 5.0
    with torch.no_grad():
        a, b = ggnn(phi, owner), ggnn(changed, owner)
    assert torch.allclose(a[owner == 0], b[owner == 0])
    assert not torch.allclose(a[owner == 1], b[owner == 1])


def test_square_rois_have_the_papers_sides_scaled():
    cfg = model_config("tc-grcnn-sr", "small", sr_units="pixels")
    model = TCGRCNN(cfg)
    box = torch.tensor([[10.0, 20.0, 30.0, 60.0]])
    part = model.rois.regions(box, "part")[0]
    tool = model.rois.regions(box, "tool")[0]
    scale = cfg.input_size[0] / 640
    assert float(part[2] - part[0]) == pytest.approx(200 * scale)
    assert float(part[3] - part[1]) == pytest.approx(200 * scale)
    assert float(tool[2] - tool[0]) == pytest.approx(300 * scale)
    assert torch.allclose((part[:2] + part[2:]) / 2, torch.tensor([20.0, 40.0]))
    orig = TCGRCNN(model_config("tc-grcnn-or", "small")).rois.regions(box, "part")
    assert torch.equal(orig, box)


@pytest.mark.parametrize("preset", ["tiny", "small"])
def test_fpn_levels_and_their_anchors(preset):
    """Strides 4, 8, 16 for the RPN and the box stage, one anchor size per level (fitted at 640
    px width, scaled), each box pooled from the level of the anchor size nearest its own."""
    cfg = model_config("tc-grcnn-sr", preset)
    model = TCGRCNN(cfg).eval()
    w, h = cfg.input_size
    levels = model.pyramid(model.trunk(torch.zeros(2, 1, h, w)))
    assert [tuple(v.shape[-2:]) for v in levels.values()] == [(h // s, w // s) for s in (4, 8, 16)]
    assert all(v.shape[1] == cfg.fpn_channels for v in levels.values())
    sizes = [max(2.0, a * cfg.scale) for a in cfg.anchor_sizes]
    assert model.rpn.anchor_generator.sizes == tuple((a,) for a in sizes)
    assert model.rpn.anchor_generator.num_anchors_per_location() == [5, 5, 5]
    pool = model.box_head.box_roi_pool
    centre = torch.tensor([w / 2, h / 2])
    boxes = torch.cat([torch.cat([centre - a / 2, centre + a / 2])[None] for a in sizes])
    with torch.no_grad():
        pool(levels, [boxes, boxes], [(h, w)] * 2)  # sets its level mapper
    assert pool.map_levels([boxes]).tolist() == [0, 1, 2]
    assert model.rois.spatial_scale == 1 / 8  # the pair branch reads the stride-8 level


@pytest.mark.parametrize("size", [(96, 128), (90, 122)])
def test_the_pyramids_top_down_pass_is_torchvisions(size):
    """`Pyramid.forward` runs the FPN's blocks itself to bring maps up faster where they double
    (96 x 128) and by `F.interpolate` where they do not (90 x 122, strides 4, 8, 16 of odd
    sizes): the maps are torchvision's `FeaturePyramidNetwork.forward`'s to the bit, and so are
    the gradients in training, which keeps torchvision's resize."""
    cfg = model_config("tc-grcnn-sr", "tiny")
    model = TCGRCNN(cfg).eval()
    torch.manual_seed(0)
    levels = [v.detach().requires_grad_() for v in model.trunk(torch.rand(2, 1, *size))]
    with torch.no_grad():
        ours = model.pyramid(levels)
        theirs = model.pyramid.fpn(dict(zip(ours, levels, strict=True)))
    assert list(ours) == list(theirs) == ["0", "1", "2"]
    assert all(torch.equal(ours[k], theirs[k]) for k in ours)

    def gradients(maps):
        return torch.autograd.grad(sum((v * v).sum() for v in maps.values()), levels)

    trained = gradients(model.pyramid(levels))
    reference = gradients(model.pyramid.fpn(dict(zip(ours, levels, strict=True))))
    assert all(torch.equal(a, b) for a, b in zip(trained, reference, strict=True))


def test_the_pyramid_stops_at_the_pair_level_on_the_labels_boxes():
    """On the labels' boxes only the pair branch reads the pyramid: `pair_only` leaves out the
    stride-4 level (the FPN's largest convolutions) and keeps the others to the bit."""
    model = TCGRCNN(model_config("tc-grcnn-sr", "tiny")).eval()
    torch.manual_seed(0)
    with torch.no_grad():
        levels = model.trunk(torch.rand(2, 1, 96, 128))
        whole, pair = model.pyramid(levels), model.pyramid(levels, pair_only=True)
    assert list(pair) == ["1", "2"] and model.pyramid.pair_level == "1"
    assert all(torch.equal(pair[k], whole[k]) for k in pair)


def test_a_config_from_before_the_fpn_builds_the_single_level_model():
    """Checkpoints without `features` (the shipped one) are single-level: layer3 for all, and
    one set of detection heads for both images."""
    old = model_config("tc-grcnn-sr", "small").to_dict()
    del old["features"], old["fpn_channels"], old["detector_heads"]
    old["anchor_sizes"] = [32.0, 64.0, 128.0, 256.0]
    cfg = ModelConfig.from_dict(old)
    assert cfg.features == "single" and cfg.detector_heads == "shared"
    model = TCGRCNN(cfg)
    assert model.pyramid.fpn is None and model.rois.spatial_scale == 1 / 16
    assert model.rpn.anchor_generator.num_anchors_per_location() == [20]
    assert not any(k.startswith(("pyramid.", "tool_")) for k in model.state_dict())
    with pytest.raises(ConfigError, match="one anchor size per level"):
        model_config("tc-grcnn-sr", "small", anchor_sizes=(32.0, 64.0, 128.0, 256.0))
    with pytest.raises(ConfigError, match="unknown features 'fp'"):
        model_config("tc-grcnn-sr", "small", features="fp")


def test_the_tool_images_have_their_own_detection_heads(samples):
    """With split heads the tool images' detections are the tool heads' alone, the parts
    images' the parts heads' alone: a piece of the tool is a negative in one, a part in the
    other."""
    cfg = model_config("tc-grcnn-sr", "tiny")
    model = TCGRCNN(cfg).eval()
    b = batch(samples, cfg)
    with torch.no_grad():
        before = model(b.tool, b.parts, views=b.views)
        for p in model.tool_box_head.parameters():
            p.add_(0.5 * torch.randn_like(p))
        after = model(b.tool, b.parts, views=b.views)
    assert not torch.equal(torch.cat(before.tool_boxes), torch.cat(after.tool_boxes))
    assert all(torch.equal(x, y) for x, y in zip(before.part_boxes, after.part_boxes, strict=True))


def test_paper_preset_is_resnet101_with_a_depth_stem():
    cfg = model_config("tc-grcnn-sr", "paper", sr_units="pixels")
    assert cfg.input_size == (640, 480)
    model = TCGRCNN(cfg)
    assert model.trunk.stem[0].in_channels == 1
    assert model.trunk.level_channels == [256, 512, 1024] and model.trunk.strides == [4, 8, 16]
    assert len(model.trunk.layer3) == 23  # ResNet-101's layer3
    # the FPN on layer1..3 as torchvision's resnet_fpn_backbone (256 channels); the pair branch
    # reads its stride-8 level
    assert model.pyramid.out_channels == 256 and model.rois.spatial_scale == 1 / 8
    assert model.pair_features.layer4.layer4[0].conv1.in_channels == 3 * 256
    assert model.rois.part_side == 200 and model.rois.tool_side == 300
    model.eval()
    with torch.no_grad():  # a forward at a quarter of the size, to keep the test quick
        K = torch.tensor([[[262.5, 0.0, 159.5], [0.0, 262.5, 119.5], [0.0, 0.0, 1.0]]])
        table = torch.tensor([0.8])
        views = Views(K, K, table, table)
        out = model(torch.zeros(1, 1, 240, 320), torch.zeros(1, 1, 240, 320), views=views)
    assert out.scores.numel() >= 1


def test_metric_square_rois_mean_the_same_at_any_distance(samples):
    """A metric square is sr_part_m at the depth of the table under the box: twice as far, half
    the pixels; at the samples' own camera, about the paper's 200 px at 640 wide."""
    from tcmodel.model.table import pixels_per_metre, scene

    cfg = model_config("tc-grcnn-sr", "small")
    assert cfg.sr_units == "metres"
    model = TCGRCNN(cfg)
    b = batch(samples, cfg, n=1)
    box = [b.targets[0]["part_boxes"][:1]]
    K, table = b.views.parts_K, b.views.parts_table
    near = pixels_per_metre(scene(b.parts, K, table, cfg.depth_scale), K, box)
    # the same table twice as far (the heights above it kept in metres)
    far = pixels_per_metre(scene(b.parts, K, table * 2, cfg.depth_scale), K, box)
    side = model.rois.regions(box[0], "part", near[0])[0]
    side = float(side[2] - side[0])
    assert side == pytest.approx(float(near[0][0]) * cfg.sr_part_m)
    assert float(far[0][0]) == pytest.approx(float(near[0][0]) / 2, rel=0.1)
    assert 0.5 * 200 * cfg.scale < side < 2 * 200 * cfg.scale
    with pytest.raises(ValueError, match="pixels per metre"):
        model.rois.regions(box[0], "part")
