"""Train the geometry branch alone on ground-truth boxes (no trunk, no detector) and report each
part's rotation error (symmetry-forgiving), attach-point error and each tool's rotation error on
held-out samples: the quick stage before training the whole model.

    .venv/bin/python bench/geometry/branch_alone.py --train /work/runs/geo/train \
        --test /work/runs/geo/test --steps 800 [--minutes M] [--geometry table|crop]

With `--init CKPT --table-refine SIDE --only-refine` it trains only an attach close-up on top of
a trained model's frozen branch, for graft.py to put back (`--table-refine SIDE`). With
`--only-tool` it trains and scores the tool's two looks alone (the parts are not read): the
quick way to compare ways of reading the tool.

A run stops at --steps, or after --minutes if that is given and comes first; with neither it
runs ten minutes.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
from types import SimpleNamespace

import numpy as np
import torch
from tcmodel.checkpoint import read_checkpoint
from tcmodel.config import ModelConfig, model_config
from tcmodel.data import ShardDataset, collate
from tcmodel.model.losses import Criterion, pad_cat
from tcmodel.model.rotations import quaternion_to_matrix
from tcmodel.model.table import scene
from tcmodel.model.table_geometry import pose_costs
from tcmodel.model.targets import jitter_boxes
from tcmodel.model.tcgrcnn import GEOMETRY_BRANCHES, GEOMETRY_WEIGHTS

OBJ_PAD = {"obj_uv": 0.0, "obj_q": 0.0, "obj_valid": False}


def inputs(batch):
    t = batch.targets
    obj = {k: pad_cat([x[k] for x in t], 1, v) for k, v in OBJ_PAD.items()}
    return dict(
        tool_q=torch.stack([x["tool_q"] for x in t]),
        centre=torch.cat([(x["part_boxes"][:, :2] + x["part_boxes"][:, 2:]) / 2 - 0.5 for x in t]),
        turns=pad_cat([x["tool_turns"][None] for x in t], 1, 0.0),
        turns_valid=pad_cat(
            [torch.ones(1, len(x["tool_turns"]), dtype=torch.bool) for x in t], 1, False
        ),
        **obj,
    )


def errors(out, x):
    """Per labelled part: (least rotation error in degrees, attach error in px at its
    equivalent nearest in rotation+attach)."""
    has = x["obj_valid"].any(-1)
    r = out.part_rotations[has]
    labels = quaternion_to_matrix(x["obj_q"][has])
    cos = ((r[:, None].transpose(-1, -2) @ labels).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    deg = torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).masked_fill(~x["obj_valid"][has], 999)
    best = deg.argmin(-1)
    rows = torch.arange(len(best))
    px = (out.part_uv[has] - x["obj_uv"][has][rows, best]).norm(dim=-1)
    centre = (x["obj_uv"][has] - x["centre"][has][:, None]).norm(dim=-1)
    centre = centre.masked_fill(~x["obj_valid"][has], 1e9).min(-1).values
    # in-image heading of the part's x axis (the tool's axis: a handle's length), modulo 180
    xp, xl = r[:, :2, 0], labels[rows, best][:, :2, 0]
    heading = torch.rad2deg(
        torch.atan2(xp[:, 1], xp[:, 0]) - torch.atan2(xl[:, 1], xl[:, 0])
    ).remainder(180)
    heading = torch.minimum(heading, 180 - heading)
    return deg[rows, best], px, centre, heading


def tool_errors(out, x):
    """Per sample: the tool's least rotation error in degrees over its turns, and (for a
    table-frame branch) that error's parts in the table frame: the heading about the table's
    normal and the tilt of the normal, in degrees (NaN for the image-plane branch)."""
    labels = tool_labels(x)
    r = out.tool_rotations[:, None]
    cos = ((r.transpose(-1, -2) @ labels).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    deg = torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).masked_fill(~x["turns_valid"], 999)
    least, g = deg.min(-1)
    heading = tilt = torch.full_like(least, math.nan)
    if out.tool_poses is not None:  # the miss R_label R^T seen in the table frame
        frames = out.tool_poses.frames
        rows = torch.arange(len(g))
        miss = frames.transpose(-1, -2) @ labels[rows, g] @ out.tool_rotations.transpose(-1, -2)
        miss = miss @ frames
        heading = torch.rad2deg(torch.atan2(miss[:, 1, 0], miss[:, 0, 0])).abs()
        tilt = torch.rad2deg(torch.arccos(miss[:, 2, 2].clamp(-1, 1)))
    return least, heading, tilt


def tool_labels(x) -> torch.Tensor:
    """(B, G, 3, 3) camera-frame rotations of each tool's turns."""
    return quaternion_to_matrix(x["turns"]) @ quaternion_to_matrix(x["tool_q"])[:, None]


def read_tool(branch, batch, boxes, depth_scale: float):
    """The table-frame branch's tool looks alone: (`Poses`, an output with the tool's fields)."""
    views = batch.views
    view = scene(batch.tool, views.tool_K, views.tool_table, depth_scale)
    poses = branch.read_tool(view, views.tool_K, boxes)
    return poses, SimpleNamespace(tool_rotations=poses.answer()[0], tool_poses=poses)


def start_from(branch: torch.nn.Module, path: str) -> None:
    """The geometry branch of a whole-model checkpoint, all but a close-up it did not have and a
    tool's second look of other cells (`--table-tool-cells`), which are then new."""
    checkpoint = read_checkpoint(path)
    saved = ModelConfig.from_dict(checkpoint["model_config"])
    cells = getattr(branch, "tool_cells", None)  # only the table branch's tool look has cells
    other_cells = cells is not None and cells != (saved.table_tool_cells or saved.table_cells)
    prefix = "geometry."
    own = {
        k[len(prefix) :]: v.float() for k, v in checkpoint["model"].items() if k.startswith(prefix)
    }
    if other_cells:
        own = {k: v for k, v in own.items() if not k.startswith("tool_net.")}
    missing, unexpected = branch.load_state_dict(own, strict=False)
    new = ("part_refine.", "tool_net.") if other_cells else ("part_refine.",)
    if unexpected or any(not k.startswith(new) for k in missing):
        raise SystemExit(f"{path}: not this branch (missing {missing}, unexpected {unexpected})")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--train", required=True, nargs="+", help="training shards (folders)")
    p.add_argument("--test", required=True)
    p.add_argument("--minutes", type=float, default=None, help="stop here if sooner")
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--test-samples", type=int, default=200)
    p.add_argument("--out", default=None, help="save the branch's state dict here")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--geometry", default="table", choices=sorted(GEOMETRY_BRANCHES))
    p.add_argument("--table-width", type=int, default=32, help="the table-frame CNNs' width")
    p.add_argument(
        "--table-cells", type=int, default=48, help="cells a side of the second look's crops"
    )
    p.add_argument("--table-tool-cells", type=int, default=0, help="the tool's (0: --table-cells)")
    p.add_argument(
        "--table-attach", default="mlp", choices=["mlp", "heatmap"], help="the attach point's head"
    )
    p.add_argument(
        "--table-refine",
        type=float,
        default=ModelConfig.table_refine,
        help="metres a side of the attach close-up (0: none; default: the model's)",
    )
    p.add_argument("--table-face", action="store_true", help="a third look for the face down")
    p.add_argument(
        "--init", default=None, help="start from this whole-model checkpoint's geometry branch"
    )
    p.add_argument(
        "--only-refine",
        action="store_true",
        help="train the close-up alone, the two looks it reads frozen (with --init)",
    )
    p.add_argument(
        "--only-tool", action="store_true", help="train and score the tool's looks alone"
    )
    a = p.parse_args()
    if a.only_refine and not (a.init and a.table_refine):
        p.error("--only-refine needs --init and --table-refine")
    if a.only_tool and (a.geometry != "table" or a.only_refine):
        p.error("--only-tool needs --geometry table and no --only-refine")
    if a.minutes is None:
        a.minutes = float("inf") if a.steps else 10.0
    torch.manual_seed(a.seed)
    torch.set_num_threads(1)
    cfg = model_config(
        "tc-grcnn-sr",
        "small",
        geometry=a.geometry,
        table_width=a.table_width,
        table_cells=a.table_cells,
        table_tool_cells=a.table_tool_cells,
        table_attach=a.table_attach,
        table_refine=a.table_refine,
        table_face=a.table_face,
        pair_shape=a.geometry == "table",
        pair_size=False,  # the branch alone: no pair to size (and no sizes to measure)
        pair_family=False,
    )
    branch = GEOMETRY_BRANCHES[a.geometry](cfg)
    if a.init:
        start_from(branch, a.init)
    trained = branch.parameters()
    if a.only_refine:
        branch.requires_grad_(False)
        branch.part_refine.requires_grad_(True)
        trained = branch.part_refine.parameters()
    if a.only_tool:
        trained = [*branch.tool_axis.parameters(), *branch.tool_net.parameters()]
    criterion = Criterion(**GEOMETRY_WEIGHTS)

    def forward(batch, tool_boxes, part_boxes):
        if a.geometry == "table":
            return branch(batch.tool, batch.parts, tool_boxes, part_boxes, batch.views)
        return branch(batch.tool, batch.parts, tool_boxes, part_boxes)

    opt = torch.optim.AdamW(trained, lr=a.lr)
    data = ShardDataset(
        a.train, cfg.input_size, cfg.depth_scale, seed=a.seed, holes_on_table=cfg.holes_on_table
    )
    stream = iter(torch.utils.data.DataLoader(data, batch_size=a.batch, collate_fn=collate))
    start, step = time.monotonic(), 0
    while time.monotonic() - start < a.minutes * 60 and step != a.steps:
        batch = next(stream)
        x = inputs(batch)
        size = cfg.input_size
        tool_boxes = [jitter_boxes(t["tool_box"], cfg.box_jitter, size) for t in batch.targets]
        part_boxes = [jitter_boxes(t["part_boxes"], cfg.box_jitter, size) for t in batch.targets]
        if a.only_tool:
            poses, _ = read_tool(branch, batch, tool_boxes, cfg.depth_scale)
            cost, *_ = pose_costs(poses, tool_labels(x))
            rot = cost.masked_fill(~x["turns_valid"], torch.inf).min(-1).values.mean()
            attach = loss = rot
        else:
            out = forward(batch, tool_boxes, part_boxes)
            w = GEOMETRY_WEIGHTS
            attach, rot = criterion.object_losses(out, batch.targets)
            loss = w["attach"] * attach + w["quaternion"] * rot
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 50 == 0:
            print(
                f"step {step} t {time.monotonic() - start:.0f}s attach {attach.item():.3f} "
                f"rot {rot.item():.3f}",
                flush=True,
            )
    minutes = (time.monotonic() - start) / 60
    branch.eval()
    test = ShardDataset(
        a.test, cfg.input_size, cfg.depth_scale, shuffle=False, epochs=1,
        holes_on_table=cfg.holes_on_table,
    )  # fmt: skip
    degs, pxs, centres, headings, tools = [], [], [], [], []
    with torch.no_grad():
        for batch in itertools.islice(
            torch.utils.data.DataLoader(test, batch_size=8, collate_fn=collate),
            a.test_samples // 8,
        ):
            x = inputs(batch)
            tool_boxes = [t["tool_box"] for t in batch.targets]
            if a.only_tool:
                _, out = read_tool(branch, batch, tool_boxes, cfg.depth_scale)
            else:
                out = forward(batch, tool_boxes, [t["part_boxes"] for t in batch.targets])
                d, px, c, h = errors(out, x)
                headings.append(h)
                degs.append(d)
                pxs.append(px * 320 / cfg.input_size[0])
                centres.append(c * 320 / cfg.input_size[0])
            tools.append(torch.stack(tool_errors(out, x), -1))
    report = {"steps": step, "minutes": round(minutes, 1)}
    if not a.only_tool:
        d, px = torch.cat(degs).numpy(), torch.cat(pxs).numpy()
        report |= {
            "parts": len(d),
            "part_rot_deg_median": float(np.median(d)),
            "part_rot_acc_30": float((d <= 30).mean()),
            "attach_px_320_mean": float(px.mean()),
            "attach_px_320_median": float(np.median(px)),
            "box_centre_px_320_mean": float(torch.cat(centres).mean()),
            "heading_deg_median": float(torch.cat(headings).median()),
        }
    tool, tool_heading, tool_tilt = torch.cat(tools).numpy().T
    near = tool <= 30
    report |= {
        "tools": len(tool),
        "tool_rot_deg_median": float(np.median(tool)),
        "tool_rot_acc_30": float((tool <= 30).mean()),
        "tool_rot_acc_10": float((tool <= 10).mean()),
        "tool_within_30_heading_deg_median": float(np.median(tool_heading[near])),
        "tool_within_30_tilt_deg_median": float(np.median(tool_tilt[near])),
    }
    print(json.dumps(report))
    if a.out:
        torch.save(branch.state_dict(), a.out)


if __name__ == "__main__":
    main()
