"""The table-frame geometry branch (model/table.py, poses.py, table_geometry.py): the table is
found in the depth, the top-down crops are metric and turn as they should, a pose splits into
face, heading, end and tilt and back, answers equal to the labels give the labels back through
the whole chain, and the branch learns a few samples' parts."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from scipy.spatial.transform import Rotation
from tcgen import GeneratorConfig
from tcgen.generate import generate_sample
from tcmodel.config import ConfigError, ModelConfig, model_config
from tcmodel.data import collate, encode
from tcmodel.model import table
from tcmodel.model.losses import Criterion, pad_cat
from tcmodel.model.poses import (
    REST,
    axis_angle,
    compose,
    decompose,
    end_of,
    yaw_of,
)
from tcmodel.model.rotations import quaternion_to_matrix, rot_z
from tcmodel.model.table import (
    Scene,
    box_rays,
    crop_windows,
    fit_tables,
    points,
    top_down,
)
from tcmodel.model.table_geometry import (
    TableGeometry,
    face_loss,
    pose_costs,
    project,
    refine_loss,
)
from tcmodel.model.tcgrcnn import GEOMETRY_WEIGHTS

CONFIG = GeneratorConfig(resolution=(160, 120))
K = torch.tensor([[200.0, 0.0, 127.5], [0.0, 200.0, 95.5], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def batch():
    cfg = model_config("tc-grcnn-sr", "tiny", geometry="table")
    samples = [generate_sample(CONFIG, 13, i) for i in range(4)]
    return cfg, collate(
        [
            encode(s, cfg.input_size, cfg.depth_scale, holes_on_table=cfg.holes_on_table)
            for s in samples
        ]
    )


def on_labels_boxes(branch: TableGeometry, b):
    """The branch's answers for a batch's tool and parts on their labelled boxes."""
    boxes = [t["tool_box"] for t in b.targets], [t["part_boxes"] for t in b.targets]
    return branch(b.tool, b.parts, *boxes, b.views)


def test_poses_split_and_compose_back():
    r = torch.tensor(Rotation.random(500, random_state=1).as_matrix(), dtype=torch.float64)
    face, yaw, tilt = decompose(r)
    torch.testing.assert_close(compose(face, yaw, tilt), r)
    assert set(face.tolist()) == set(range(6))
    assert float(tilt.norm(dim=-1).max()) <= math.sqrt(2 / 3) + 1e-9  # the most-up axis
    for c in range(6):  # Rest[c] lifts axis c: lying on that face, no heading, no tilt
        f, y, t = decompose(REST[c].double())
        assert int(f) == c and abs(float(y)) < 1e-9 and float(t.norm()) < 1e-9


@pytest.mark.parametrize("yaw_deg", [0.0, 89.0, 91.0, 179.0, -179.0, -91.0])
def test_the_end_is_read_against_the_predicted_axis(yaw_deg):
    """Across the half-turn wrap (the axis angle jumps from +90 to -90 degrees), heading modulo
    180 plus the end taken against that same axis still gives the heading back."""
    yaw = torch.tensor(math.radians(yaw_deg))
    axis = axis_angle(torch.stack([(2 * yaw).cos(), (2 * yaw).sin()]))
    back = yaw_of(axis, end_of(yaw, axis))
    assert math.isclose(math.cos(float(back - yaw)), 1.0, abs_tol=1e-9)


def plane_image(tilt_deg: float, block: tuple[slice, slice] | None = None) -> tuple:
    """A (1, 1, 192, 256) prepared image of a table 0.8 m away tilted about the camera's x axis,
    with an optional 2 cm tall block, and its (B,) table depth."""
    v, u = torch.meshgrid(torch.arange(192.0), torch.arange(256.0), indexing="ij")
    a = math.radians(tilt_deg)
    n = torch.tensor([0.0, math.sin(a), -math.cos(a)])  # towards the camera
    rays = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)], -1)
    depth = 0.8 * (-n[2]) / -(rays @ n)  # plane through (0, 0, 0.8)
    if block is not None:
        depth[block] -= 0.02 / float(-n[2]) * 1.0
    table = depth.median()
    return ((table - depth) / 0.05)[None, None], table[None], n


def test_the_table_is_found_under_a_tilted_camera():
    image, table, n = plane_image(25.0, (slice(80, 110), slice(100, 160)))
    xyz = points(image, K[None], table, 0.05)
    tables = fit_tables(xyz)
    assert float((tables.normal[0] * n).sum()) > math.cos(math.radians(0.5))
    heights = tables.heights(xyz)[0]
    assert float(heights[:40].abs().max()) < 1e-3  # the bare table
    assert float(heights[90, 130]) == pytest.approx(0.02, abs=2e-3)
    frames = tables.frames[0]
    torch.testing.assert_close(frames.T @ frames, torch.eye(3), atol=1e-5, rtol=0)
    assert float(torch.linalg.det(frames)) == pytest.approx(1.0, abs=1e-5)


def flat_scene(image: torch.Tensor) -> Scene:
    return Scene.of(points(image, K[None], torch.tensor([0.8]), 0.05))


@pytest.mark.parametrize("angle", [0.0, math.pi / 2, 0.7, -2.5])
def test_a_top_down_crop_is_metric_and_turns_the_scene_back(angle):
    """A 4 cm x 2 cm block 6 cm right of the crop centre (a camera looking straight down, 0.8 m
    away): in the crop it covers about its area in cells, and its centre lies at the offset
    turned by -angle."""
    image = torch.zeros(1, 1, 192, 256)
    px = 200 / 0.8  # pixels per metre at the table
    u0, v0 = 127.5 + 0.06 * px, 95.5
    us = slice(round(u0 - 0.02 * px), round(u0 + 0.02 * px))
    vs = slice(round(v0 - 0.01 * px), round(v0 + 0.01 * px))
    image[0, 0, vs, us] = 0.4  # 2 cm tall
    view = flat_scene(image)
    tables = view.tables
    centre = tables.under(
        box_rays(torch.tensor([[118.0, 86.0, 138.0, 106.0]]), K[None]), torch.tensor([0])
    )
    side, size = 0.24, 48
    crop = top_down(
        view, view.heights / 0.05, K[None], torch.tensor([0]), centre, torch.tensor([angle]),
        side, size,
    )[0, 0]  # fmt: skip
    cells = crop > 0.2
    cell_area = (side / size) ** 2
    assert float(cells.sum()) * cell_area == pytest.approx(0.04 * 0.02, rel=0.35)
    rows, cols = torch.nonzero(cells, as_tuple=True)
    seen = (
        torch.stack(
            [(cols.float().mean() + 0.5) / size - 0.5, (rows.float().mean() + 0.5) / size - 0.5]
        )
        * side
    )
    # the table frame's x is the camera's x; its y is z x x, the camera's -y seen from above
    offset = (tables.frames[0].T @ torch.tensor([0.06, 0.0, 0.0]))[:2]
    c, s = math.cos(angle), math.sin(angle)
    expected = torch.tensor([c * offset[0] + s * offset[1], -s * offset[0] + c * offset[1]])
    torch.testing.assert_close(seen, expected, atol=0.01, rtol=0)


def tilted_scene(tilt_deg: float) -> torch.Tensor:
    """(1, h, w, 3) points of a camera 0.6 m above a table it looks at tilted by `tilt_deg`
    about its x axis, with ten random blocks 1-6 cm tall on it."""
    g = torch.Generator().manual_seed(5)
    h, w = 192, 256
    v, u = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    rays = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones(h, w)], -1)
    t = math.radians(tilt_deg)
    normal = torch.tensor([0.0, -math.sin(t), -math.cos(t)])  # towards the camera
    height = torch.zeros(h, w)
    for _ in range(10):
        v0, u0 = (
            int(torch.randint(0, h - 30, (1,), generator=g)),
            int(torch.randint(0, w - 30, (1,), generator=g)),
        )
        height[v0 : v0 + 30, u0 : u0 + 20] = 0.01 + 0.05 * float(torch.rand(1, generator=g))
    # the point on each ray `height` above the plane n . X + 0.6 = 0
    depth = (0.6 - height) / -(rays * normal).sum(-1)
    return (rays * depth[..., None])[None]


@pytest.mark.parametrize("tilt", [0.0, 30.0])
def test_a_crop_window_holds_every_pixel_that_lands_in_the_crop(tilt):
    """`top_down` reads only each crop's window of pixels: every pixel whose point lies over the
    crop's turned square is inside it, and the window is smaller than the image."""
    xyz = tilted_scene(tilt)
    view = Scene.of(xyz)
    tables = view.tables
    g = torch.Generator().manual_seed(0)
    n = 12
    pixels = torch.rand(n, 2, generator=g) * torch.tensor([256.0, 192.0])
    rays = box_rays(torch.cat([pixels, pixels + 1], 1), K.expand(n, 3, 3))
    owner = torch.zeros(n, dtype=torch.long)
    centres = tables.under(rays, owner)
    angles = torch.rand(n, generator=g) * 2 * math.pi
    side = 0.2
    windows = crop_windows(view, K[None], owner, centres, angles, side)
    for (v0, v1, u0, u1), centre, angle in zip(windows, centres, angles, strict=True):
        local = (xyz[0] - centre) @ tables.frames[0, :, :2]
        turned = local @ rot_z(-angle)[:2, :2].T
        over = (turned.abs() < side / 2).all(-1)
        window = torch.zeros_like(over)
        window[v0:v1, u0:u1] = True
        assert over.any()
        assert not (over & ~window).any()
        assert (v1 - v0) * (u1 - u0) < 0.5 * 256 * 192


@pytest.mark.parametrize("tilt, lift", [(0.0, 0.0), (30.0, 0.0), (30.0, 0.05)])
def test_top_down_reads_the_same_maps_from_the_windows_as_from_every_pixel(tilt, lift, monkeypatch):
    """Reading only the windows changes no cell, with the crop centres on the table or `lift`
    metres above it."""
    view = Scene.of(tilted_scene(tilt))
    tables = view.tables
    g = torch.Generator().manual_seed(1)
    n = 8
    pixels = torch.rand(n, 2, generator=g) * torch.tensor([256.0, 192.0])
    owner = torch.zeros(n, dtype=torch.long)
    rays = box_rays(torch.cat([pixels, pixels + 1], 1), K.expand(n, 3, 3))
    centres = tables.under(rays, owner) + lift * tables.normal[owner]
    angles = torch.rand(n, generator=g) * 2 * math.pi
    args = (view, view.heights, K[None], owner, centres, angles, 0.2, 48)
    windowed = top_down(*args)
    monkeypatch.setattr(table, "crop_windows", lambda *a: [(0, 192, 0, 256)] * n)
    assert torch.equal(windowed, top_down(*args))
    assert (windowed > 0.005).any()


@pytest.mark.parametrize("attach", ["mlp", "heatmap"])
def test_answers_equal_to_the_labels_give_the_labels_back(batch, attach):
    """Filling the branch's answers from the labels' own face, heading, end, tilt and attach
    point (in each crop's turned frame, heading-aligned for the regressed point and in the
    crop's own frame for the heatmaps') returns each part's camera-frame rotation and attach
    pixel: the table fit, the frames, the turns and the projection agree with the labels."""
    cfg, b = batch
    branch = TableGeometry(dataclasses.replace(cfg, table_attach=attach)).train()
    out = on_labels_boxes(branch, b)
    p = out.part_poses
    obj = lambda k, v: pad_cat([t[k] for t in b.targets], 1, v)[:, 0]  # noqa: E731
    valid = obj("obj_valid", False)
    labels = quaternion_to_matrix(obj("obj_q", 0.0))
    face, yaw, tilt = decompose(p.frames.transpose(-1, -2) @ labels)
    n = len(face)
    rows = torch.arange(n)
    p.doubled = torch.zeros(n, 6, 2)
    p.doubled[rows, face] = torch.stack([(2 * yaw).cos(), (2 * yaw).sin()], -1)
    end = end_of(yaw, axis_angle(p.doubled[rows, face]))
    p.logits = torch.zeros(n, 6, 2)
    p.logits[rows, face, end] = 10.0
    p.tilt = torch.zeros(n, 6, 2)
    p.tilt[rows, face] = tilt
    offset = (obj("obj_xyz", 0.0) - p.centres)[..., None]
    local = p.frames.transpose(-1, -2) @ offset
    if not p.attach_in_crop:
        local = rot_z(yaw).transpose(-1, -2) @ local
    local = local[..., 0]
    p.attach = torch.zeros(n, 6, 2, 3)
    p.attach[rows, face, end] = local / p.side
    r, f, e, y = p.answer()
    assert int(valid.sum()) >= 4
    torch.testing.assert_close(r[valid], labels[valid], atol=1e-4, rtol=0)
    uv = project(p.points(f, e, y), p.K)
    torch.testing.assert_close(uv[valid], obj("obj_uv", 0.0)[valid], atol=1e-2, rtol=0)
    # and the second look's cost of that answer is its classes' cross-entropy alone
    p.axis = None
    cost, *_ = pose_costs(p, labels[:, None])
    assert float(cost[valid].max()) < 1e-3


def test_a_symmetric_twin_costs_what_the_label_costs(batch):
    """A part's label and the label turned by a half turn about the part's own up axis (a twin
    for a part with that symmetry) cost the same when each is the prediction."""
    cfg, b = batch
    branch = TableGeometry(cfg).eval()
    out = on_labels_boxes(branch, b)
    p = out.part_poses
    labels = torch.tensor(
        Rotation.random(len(p.logits), random_state=2).as_matrix(), dtype=torch.float32
    )
    half = torch.tensor(Rotation.from_rotvec([0, 0, math.pi]).as_matrix(), dtype=torch.float32)
    twins = p.frames @ half @ p.frames.transpose(-1, -2) @ labels  # turned about the table's z
    both = torch.stack([labels, twins], 1)
    cost, face, *_ = pose_costs(p, both)
    assert bool((face[:, 0] == face[:, 1]).all())  # a turn about the table's normal keeps the face
    # at the start every answer is near even odds, so the costs are near each other
    torch.testing.assert_close(cost[:, 0], cost[:, 1], atol=0.1, rtol=0)


def test_the_branch_learns_the_parts_of_a_few_samples(batch):
    """Trained alone on four samples' ground-truth boxes (turned crops), the branch gets their
    parts' rotations to a small error (symmetry-forgiving) and attach points to a few pixels,
    with every look on: the attach close-up and the face look (one run: each costs a minute)."""
    torch.manual_seed(0)
    cfg, b = batch
    branch = TableGeometry(dataclasses.replace(cfg, table_refine=0.16, table_face=True))
    criterion = Criterion(**GEOMETRY_WEIGHTS)
    tool_boxes = [t["tool_box"] for t in b.targets]
    part_boxes = [t["part_boxes"] for t in b.targets]
    opt = torch.optim.AdamW(branch.parameters(), lr=2e-3)
    for _ in range(250):
        attach, rotation = criterion.object_losses(
            branch(b.tool, b.parts, tool_boxes, part_boxes, b.views), b.targets
        )
        opt.zero_grad()
        (4 * attach + rotation).backward()
        opt.step()
    branch.eval()
    with torch.no_grad():
        out = branch(b.tool, b.parts, tool_boxes, part_boxes, b.views)
    valid = pad_cat([t["obj_valid"] for t in b.targets], 1, False)
    has = valid.any(-1)
    labels = quaternion_to_matrix(pad_cat([t["obj_q"] for t in b.targets], 1, 0.0))[has]
    r = out.part_rotations[has]
    cos = ((r[:, None].transpose(-1, -2) @ labels).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    deg = torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).masked_fill(~valid[has], 180.0)
    errors, nearest = deg.min(-1)
    assert float(errors.median()) < 10.0, errors
    uv = pad_cat([t["obj_uv"] for t in b.targets], 1, 0.0)[has][torch.arange(len(nearest)), nearest]
    assert float((out.part_uv[has] - uv).norm(dim=-1).median()) < 3.0


def test_a_table_frame_model_asks_for_the_camera(batch):
    """Without the camera there are no metres: predict() says what is missing."""
    from tcmodel.model import TCGRCNN
    from tcmodel.predict import Predictor

    cfg, _ = batch
    sample = generate_sample(CONFIG, 13, 0)
    predictor = Predictor(TCGRCNN(cfg), cfg)
    with pytest.raises(ValueError, match="camera"):
        predictor.predict(sample.tool_depth, sample.parts_depth, None)
    result = predictor.predict(sample.tool_depth, sample.parts_depth, sample.camera)
    assert result.prediction.quaternions.shape[-1] == 4


def test_the_branch_width_is_the_configs():
    """`table_width` sets every table-frame CNN's width (the capacity measurement's knob), and
    the shape vector the pairs read keeps its size."""
    for width in (8, 64):
        branch = TableGeometry(model_config("tc-grcnn-sr", "tiny", table_width=width))
        for net in (branch.part_net, branch.tool_net, branch.part_axis, branch.tool_axis):
            assert net.features[0].out_channels == width
            assert net.mlp[-1].in_features == 256


def crop_sizes(monkeypatch) -> list[int]:
    """The cells a side of every top-down map the branch makes from now on, in order."""
    from tcmodel.model import table_geometry

    sizes: list[int] = []
    real = table_geometry.top_down

    def recorded(*args):
        sizes.append(args[-1])
        return real(*args)

    monkeypatch.setattr(table_geometry, "top_down", recorded)
    return sizes


def test_the_second_look_reads_finer_cells_when_asked(batch, monkeypatch):
    """`table_cells` = 96 makes the second look's maps (face and end) 96 cells a side while the
    first look (the heading) stays at 48, and the answers keep their shapes."""
    cfg, b = batch
    sizes = crop_sizes(monkeypatch)
    fine = TableGeometry(dataclasses.replace(cfg, table_cells=96)).eval()
    out = on_labels_boxes(fine, b)
    assert sizes == [48, 96, 48, 96]  # parts' two looks, then the tool's
    n = sum(len(t["part_boxes"]) for t in b.targets)
    assert out.part_rotations.shape == (n, 3, 3) and out.part_uv.shape == (n, 2)
    assert out.part_poses.embedding.shape == (n, 256)


def test_the_tools_second_look_has_its_own_cells(batch, monkeypatch):
    """`table_tool_cells` sets the tool's second look apart from the parts' (`table_cells`),
    and 0 leaves it at the parts'."""
    cfg, b = batch
    sizes = crop_sizes(monkeypatch)
    for tool_cells, expected in ((96, [48, 48, 48, 96]), (0, [48, 96, 48, 96])):
        sizes.clear()
        parts_cells = 48 if tool_cells else 96
        over = dict(table_cells=parts_cells, table_tool_cells=tool_cells)
        out = on_labels_boxes(TableGeometry(dataclasses.replace(cfg, **over)).eval(), b)
        assert sizes == expected
        assert out.tool_rotations.shape == (len(b.targets), 3, 3)


def test_the_close_up_is_centred_under_the_second_looks_point_and_gives_labels_back(batch):
    """`table_refine`: the third look is centred on the table under the second look's attach
    point and turned onto its heading; an answer equal to a label's offset in that frame makes
    the label's attach pixel and costs nothing, a wrong one costs its L1, and a label outside
    the close-up (the second look took the other end) is not learnt from."""
    cfg, b = batch
    branch = TableGeometry(dataclasses.replace(cfg, table_refine=0.16)).eval()
    out = on_labels_boxes(branch, b)
    p = out.part_poses
    _, face, end, yaw = p.answer()
    second = p.points(face, end, yaw)
    below = p.refine_centres - second  # straight down onto the table: along its normal
    torch.testing.assert_close(
        below.norm(dim=-1), (below * p.frames[..., 2]).sum(-1).abs(), atol=1e-5, rtol=0
    )
    torch.testing.assert_close(p.refine_frames, p.frames @ rot_z(yaw), atol=1e-5, rtol=0)
    torch.testing.assert_close(out.part_uv, project(p.refined, p.K))
    obj = lambda k, v: pad_cat([t[k] for t in b.targets], 1, v)  # noqa: E731
    labels, valid = obj("obj_xyz", 0.0), obj("obj_valid", False)
    # move each close-up onto its part's first label so that the label lies inside it
    p.refine_centres = labels[:, 0] + torch.tensor([0.01, -0.02, 0.0])
    offset = (labels[:, 0] - p.refine_centres)[..., None]
    exact = (p.refine_frames.transpose(-1, -2) @ offset)[..., 0] / p.refine_side
    p.refine_local = exact
    p.refined = p.refine_centres + (p.refine_frames @ (exact * p.refine_side)[..., None])[..., 0]
    has = valid[:, 0]
    assert int(has.sum()) >= 4
    torch.testing.assert_close(
        project(p.refined, p.K)[has], obj("obj_uv", 0.0)[:, 0][has], atol=1e-2, rtol=0
    )
    first = valid & (torch.arange(valid.shape[1]) == 0)
    assert float(refine_loss(p, labels, first)) < 1e-6
    p.refine_local = exact + torch.tensor([0.1, 0.0, 0.0])
    torch.testing.assert_close(refine_loss(p, labels, first), torch.tensor(0.1 / 3))
    far = labels + p.refine_frames[:, None, :, 0] * p.refine_side  # a side away along x
    assert float(refine_loss(p, far, first)) == 0.0


def test_the_face_look_picks_the_face_and_keeps_the_second_looks_end(batch):
    """`table_face`: the answer's face is the face look's, its heading the one of that face
    that points the way the second look's did; the loss asks the face of a label whose x axis
    points that way, and nothing of a part whose labels all point the other way."""
    cfg, b = batch
    branch = TableGeometry(dataclasses.replace(cfg, table_face=True)).eval()
    p = on_labels_boxes(branch, b).part_poses
    second = dataclasses.replace(p, faces=None)
    _, _, _, yaw = second.answer()
    torch.testing.assert_close(p.face_yaw, yaw)
    for want in range(6):  # each face in turn, whatever the second look said
        p.faces = torch.nn.functional.one_hot(torch.full((len(yaw),), want), 6).float() * 50
        _, face, _, turned = p.answer()
        assert bool((face == want).all())
        assert bool((torch.cos(turned - yaw) > 0).all()), "the end was not kept"
        rows = torch.arange(len(face))
        torch.testing.assert_close(
            turned.remainder(math.pi), axis_angle(p.doubled[rows, face]).remainder(math.pi)
        )
    # a label with its -y axis up (class 4) and its x axis along the second look's heading, and
    # the same turned by a half turn about the table's normal, pointing the other way
    label_face = torch.full((len(yaw),), 4)
    along = p.frames @ compose(label_face, yaw, torch.zeros(len(yaw), 2))
    back = p.frames @ compose(label_face, yaw + math.pi, torch.zeros(len(yaw), 2))
    p.faces = torch.nn.functional.one_hot(label_face, 6).float() * 50
    assert float(face_loss(p, along)) < 1e-6
    assert float(face_loss(p, back)) == 0.0  # not asked
    p.faces = torch.zeros(len(yaw), 6)
    torch.testing.assert_close(face_loss(p, along), torch.tensor(math.log(6)))


def test_new_models_have_a_close_up_and_old_checkpoints_none():
    """The close-up is on for new models; a checkpoint's config from before it has no
    `table_refine` and must build without one, or its weights would not fit."""
    assert model_config("tc-grcnn-sr", "small").table_refine == 0.1
    assert model_config("tc-grcnn-sr", "tiny").table_refine == 0.0  # too coarse a picture for it
    old = model_config("tc-grcnn-sr", "small").to_dict()
    del old["table_refine"]
    assert ModelConfig.from_dict(old).table_refine == 0.0
    assert TableGeometry(ModelConfig.from_dict(old)).part_refine is None


@pytest.mark.parametrize("side", [-0.1, 0.32, 0.5])
def test_the_close_up_is_smaller_than_the_second_look(side):
    with pytest.raises(ConfigError, match="table_refine"):
        model_config("tc-grcnn-sr", "tiny", table_refine=side)


@pytest.mark.parametrize("cells", [24, 72, 144])
@pytest.mark.parametrize("field", ["table_cells", "table_tool_cells"])
def test_the_second_looks_cells_are_48_times_a_power_of_two(cells, field):
    with pytest.raises(ConfigError, match=field):
        model_config("tc-grcnn-sr", "tiny", **{field: cells})


def test_a_heatmap_cell_is_where_the_map_cell_under_it_is():
    """A 24x24 feature cell sits over the 48-cell map's cell 2j (a 3x3 convolution of stride 2
    and padding 1), and `AttachMaps` gives a heatmap peaked there that map cell's centre in
    crop sides, as `top_down` lays its cells out: x along columns, y along rows."""
    from tcmodel.model.attach_maps import AttachMaps

    conv = torch.nn.Conv2d(1, 1, 3, 2, 1, bias=False)
    with torch.no_grad():
        conv.weight.zero_()
        conv.weight[0, 0, 1, 1] = 1.0
    delta = torch.zeros(1, 1, 48, 48)
    delta[0, 0, 2 * 7, 2 * 19] = 1.0
    assert torch.nonzero(conv(delta)[0, 0]).tolist() == [[7, 19]]
    maps = AttachMaps(8, 16, 1, 48, "group")
    with torch.no_grad():  # a flat heatmap: its expectation is the mean of the cell centres
        maps.mix[-1].weight.zero_()
        maps.mix[-1].bias.zero_()
    centres = maps.centres(24, delta)
    torch.testing.assert_close(centres[19], torch.tensor((2 * 19 + 0.5) / 48 - 0.5))
    # the top_down cell of a point at offset x lies at floor(x * 48 + 24): its centre is there
    x = float(centres[19])
    assert math.floor(x * 48 + 24) == 2 * 19
    flat = maps(torch.zeros(2, 8, 24, 24), torch.zeros(2, 16, 6, 6))
    torch.testing.assert_close(flat, torch.full((2, 1, 2), float(centres.mean())))
