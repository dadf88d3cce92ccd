"""The geometry branch (tcmodel.model.geometry) on tcgen's own samples: per-object labels
assemble into the pair labels, a turned crop turns its content as `rot_z` says, and the branch
learns the rotations of a few samples' parts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from tcgen import GeneratorConfig
from tcgen.generate import generate_sample
from tcmodel.config import model_config
from tcmodel.data import collate, encode
from tcmodel.model.geometry import CROP, GeometryBranch, ObjectGeometry, assemble, crops
from tcmodel.model.losses import object_losses, pad_cat
from tcmodel.model.pairs import enumerate_pairs
from tcmodel.model.rotations import (
    matrix_to_quaternion,
    quaternion_to_matrix,
    rot_z,
    rotation_from_6d,
)

CONFIG = GeneratorConfig(resolution=(160, 120))
OBJ_PAD = {"obj_uv": 0.0, "obj_q": 0.0, "obj_valid": False}


@pytest.fixture(scope="module")
def samples():
    return [generate_sample(CONFIG, 13, i) for i in range(4)]


def matrices(quaternions) -> torch.Tensor:
    return torch.tensor(
        Rotation.from_quat(np.asarray(quaternions)).as_matrix(), dtype=torch.float32
    )


def test_label_perfect_objects_assemble_into_the_pair_labels(samples):
    """Each part's pose and the tool's pose, put through `assemble`, give every labelled pair's
    attach points (pixels and 3D) and quaternions R_tool R_k^T; and `encode`'s per-object labels
    are the poses."""
    checked = 0
    for s in samples:
        n = len(s.parts)
        positions = np.array([p.pose.position for p in s.parts])
        objects = ObjectGeometry(
            part_rotations=matrices([p.pose.orientation for p in s.parts]),
            part_uv=torch.tensor(s.camera.project(positions), dtype=torch.float32),
            part_side=1.0,
            tool_rotations=matrices([s.tool.pose.orientation]),
            part_xyz=torch.tensor(positions, dtype=torch.float32),
        )
        pairs, owner = enumerate_pairs([n], device=torch.device("cpu"))
        uv, _, q, xyz = assemble(objects, pairs, owner, [n])
        labels = {tuple(p.parts): p for p in s.pairs}
        for k, (i, j) in enumerate(pairs.tolist()):
            label = labels.get((i, j)) or labels[(j, i)]
            if label.fitness <= 0:
                continue
            order = [0, 1] if label.parts[0] == i else [1, 0]
            q_label = torch.tensor(label.quaternions, dtype=torch.float32)[order]
            sign = torch.sign((q[k] * q_label).sum(-1, keepdim=True))
            torch.testing.assert_close(q[k] * sign, q_label, atol=1e-4, rtol=0)
            uv_label = torch.tensor(label.attach_uv, dtype=torch.float32)[order]
            torch.testing.assert_close(uv[k], uv_label, atol=1e-3, rtol=0)
            xyz_label = torch.tensor(label.attach_xyz, dtype=torch.float32)[order]
            torch.testing.assert_close(xyz[k], xyz_label, atol=1e-5, rtol=0)
            checked += 1
        target = encode(s, (160, 120), 0.05)["target"]
        has = target["obj_valid"].any(-1)
        r = quaternion_to_matrix(target["obj_q"][:, 0])[has]
        torch.testing.assert_close(r, objects.part_rotations[has], atol=1e-4, rtol=0)
    assert checked >= len(samples)


def test_rotation_conversions_round_trip():
    q = torch.nn.functional.normalize(
        torch.randn(64, 4, generator=torch.Generator().manual_seed(0))
    )
    r = quaternion_to_matrix(q)
    torch.testing.assert_close(r, torch.tensor(Rotation.from_quat(q.numpy()).as_matrix()).float())
    back = matrix_to_quaternion(r)
    torch.testing.assert_close(back * torch.sign((back * q).sum(-1, keepdim=True)), q)
    assert bool((back[:, 3] >= 0).all())
    six = torch.randn(16, 6)
    m = rotation_from_6d(six)
    torch.testing.assert_close(m @ m.transpose(-1, -2), torch.eye(3).expand(16, 3, 3))
    torch.testing.assert_close(torch.linalg.det(m), torch.ones(16))


@pytest.mark.parametrize("angle", [0.0, math.pi / 2, 0.7, -2.5])
def test_a_turned_crop_shows_the_scene_turned_back(angle):
    """Content at image offset x from the box centre appears in a crop turned by `angle` at
    Rot(-angle) x: the branch undoes it with rot_z(angle)."""
    image = torch.zeros(1, 1, 192, 256)
    image[0, 0, 108:113, 148:153] = 1.0  # a blob 30 px right of the box centre
    box = torch.tensor([[100.0, 80.0, 141.0, 141.0]])  # centre (120.5, 110.5)
    crop = crops(image, [box], 96.0, torch.tensor([angle]))[0, 0]
    v, u = divmod(int(crop.argmax()), CROP)
    seen = torch.tensor([(u + 0.5) / CROP - 0.5, (v + 0.5) / CROP - 0.5, 0.0]) * 96
    back = rot_z(torch.tensor(angle)) @ seen
    torch.testing.assert_close(back[:2], torch.tensor([30.0, 0.0]), atol=2.5, rtol=0)


def geodesic_deg(r: torch.Tensor, labels: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(N,) least angle from each predicted rotation to any of its valid equivalents."""
    cos = ((r[:, None].transpose(-1, -2) @ labels).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    angle = torch.rad2deg(torch.arccos(cos.clamp(-1, 1)))
    return angle.masked_fill(~valid, 180.0).min(-1).values


def test_the_branch_overfits_the_parts_of_a_few_samples(samples):
    """Trained alone on four samples' ground-truth boxes (in-plane turns on), the branch gets
    their parts' rotations (symmetry-forgiving) to a small error at evaluation in 300 steps
    (about 30 s on one free core)."""
    torch.manual_seed(0)
    cfg = model_config("tc-grcnn-sr", "tiny")
    branch = GeometryBranch(cfg)
    items = [
        encode(s, cfg.input_size, cfg.depth_scale, holes_on_table=cfg.holes_on_table)
        for s in samples
    ]
    batch = collate(items)
    t = batch.targets
    tool_boxes = [x["tool_box"] for x in t]
    part_boxes = [x["part_boxes"] for x in t]
    obj = {k: pad_cat([x[k] for x in t], 1, v) for k, v in OBJ_PAD.items()}
    tool_q = torch.stack([x["tool_q"] for x in t])
    turns = pad_cat([x["tool_turns"][None] for x in t], 1, 0.0)
    turns_valid = pad_cat(
        [torch.ones(1, len(x["tool_turns"]), dtype=torch.bool) for x in t], 1, False
    )
    opt = torch.optim.AdamW(branch.parameters(), lr=2e-3)
    for _ in range(300):
        out = branch(batch.tool, batch.parts, tool_boxes, part_boxes)
        attach, rotation = object_losses(
            out, obj["obj_uv"], obj["obj_q"], obj["obj_valid"], tool_q, turns, turns_valid, 4.0
        )
        opt.zero_grad()
        (4 * attach + rotation).backward()
        opt.step()
    branch.eval()
    with torch.no_grad():
        out = branch(batch.tool, batch.parts, tool_boxes, part_boxes)
    has = obj["obj_valid"].any(-1)
    errors = geodesic_deg(
        out.part_rotations[has], quaternion_to_matrix(obj["obj_q"][has]), obj["obj_valid"][has]
    )
    assert float(errors.median()) < 15.0, errors


def test_a_crop_is_levelled_to_its_own_table():
    """A table tilted across the image reads as a ramp; in the crop it is flat at 0 and a block
    on it keeps its height."""
    v, u = torch.meshgrid(torch.arange(192.0), torch.arange(256.0), indexing="ij")
    image = (0.02 * u - 0.015 * v)[None, None].clone()  # a ramp of several units
    image[0, 0, 100:110, 110:140] += 0.4  # a 2 cm block
    crop = crops(image, [torch.tensor([[100.0, 80.0, 150.0, 130.0]])], 96.0, None)[0, 0]
    assert float(crop[:8].abs().max()) < 0.02  # the table, top rows
    assert float(crop.max()) == pytest.approx(0.4, abs=0.03)


def test_checkpoints_from_before_the_branch_keep_their_heads():
    cfg = model_config("tc-grcnn-sr", "tiny")
    assert cfg.geometry == "table"
    # written before the branch, so before the pairs' shape, size and family terms that read it
    before = ("geometry", "pair_shape", "pair_size", "pair_family")
    old = {k: v for k, v in cfg.to_dict().items() if k not in before}
    assert type(cfg).from_dict(old).geometry == "heads"
