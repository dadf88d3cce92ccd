"""Where the table-frame branch's rotation error comes from, per labelled part of held-out
samples on their ground-truth boxes: is the face down right (that of any of the part's listed
equivalents), and given the face, is the end reversed, is the heading right; by part thickness
and by symmetry.

    .venv/bin/python bench/geometry/where_wrong.py --branch runs/branch.pt \
        --shards /work/runs/geo/test --samples 160
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json

import numpy as np
import torch
from tcmodel.config import ModelConfig, model_config
from tcmodel.data import ShardDataset, collate
from tcmodel.model.losses import pad_cat
from tcmodel.model.poses import decompose
from tcmodel.model.rotations import quaternion_to_matrix
from tcmodel.model.table import box_owners, box_rays, project, scene, top_down
from tcmodel.model.table_geometry import TableGeometry

THICKNESS = [0.0, 0.008, 0.015, 0.03, 1.0]  # m: bins of a part's height above the table


def thickness(batch, depth_scale: float) -> torch.Tensor:
    """(N,) each part's height: the 98th percentile of the middle of its top-down map."""
    view = scene(batch.parts, batch.views.parts_K, batch.views.parts_table, depth_scale)
    xyz, tables = view.xyz, view.tables
    boxes = [t["part_boxes"] for t in batch.targets]
    owner = box_owners(boxes)
    centres = tables.under(box_rays(torch.cat(boxes), batch.views.parts_K[owner]), owner)
    maps = top_down(
        xyz,
        tables.heights(xyz),
        tables,
        batch.views.parts_K,
        owner,
        centres,
        torch.zeros(len(owner)),
        0.32,
        48,
    )
    return maps[:, 0, 12:36, 12:36].flatten(1).quantile(0.98, dim=1)


def branch_weights(path: str) -> tuple[dict[str, torch.Tensor], dict]:
    """A branch's state dict from `branch_alone.py --out`, or the `geometry.` weights of a
    whole model's training checkpoint (`RUN/last.pt`); and the model config fields the
    checkpoint records (none for a branch alone)."""
    saved = torch.load(path, map_location="cpu", weights_only=True)
    if "model" not in saved:
        return saved, {}
    prefix = "geometry."
    weights = {k[len(prefix) :]: v for k, v in saved["model"].items() if k.startswith(prefix)}
    return weights, saved.get("model_config", {})


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument(
        "--branch",
        required=True,
        help="a table-frame branch's state dict, or a training checkpoint whose branch to score",
    )
    p.add_argument("--shards", required=True)
    p.add_argument("--samples", type=int, default=160)
    p.add_argument(
        "--table-cells",
        type=int,
        default=None,
        help="the second look's cells of a branch alone (a whole model's checkpoint says)",
    )
    p.add_argument("--table-attach", choices=["mlp", "heatmap"], help="as --table-cells")
    p.add_argument(
        "--table-refine", type=float, help="the close-up's side of a branch alone (default 0.1)"
    )
    a = p.parse_args()
    torch.set_num_threads(1)
    weights, saved = branch_weights(a.branch)
    cells = a.table_cells or saved.get("table_cells", 48)
    attach = a.table_attach or saved.get("table_attach", "mlp")
    # a branch alone has a close-up (of the default side unless told) and a face look when its
    # weights do; a whole model's checkpoint says
    has = {k.split(".")[0] for k in weights}
    refine = saved.get("table_refine", ModelConfig.table_refine if "part_refine" in has else 0.0)
    if a.table_refine is not None:
        refine = a.table_refine
    cfg = model_config(
        "tc-grcnn-sr",
        "small",
        geometry="table",
        table_cells=cells,
        table_attach=attach,
        table_refine=refine,
        table_face="part_face" in has,
    )
    branch = TableGeometry(cfg)
    branch.load_state_dict(weights)
    branch.eval()
    data = ShardDataset(
        a.shards, cfg.input_size, cfg.depth_scale, shuffle=False, epochs=1,
        holes_on_table=cfg.holes_on_table,
    )  # fmt: skip
    loader = torch.utils.data.DataLoader(data, batch_size=8, collate_fn=collate)
    rows = []
    with torch.no_grad():
        for batch in itertools.islice(loader, a.samples // 8):
            t = batch.targets
            out = branch(
                batch.tool,
                batch.parts,
                [x["tool_box"] for x in t],
                [x["part_boxes"] for x in t],
                batch.views,
            )
            poses = out.part_poses
            valid = pad_cat([x["obj_valid"] for x in t], 1, False)
            labels = quaternion_to_matrix(pad_cat([x["obj_q"] for x in t], 1, 0.0))
            label_face, label_yaw, _ = decompose(poses.frames.transpose(-1, -2)[:, None] @ labels)
            r, face, end, yaw = poses.answer()
            cos = (
                (r[:, None].transpose(-1, -2) @ labels).diagonal(dim1=-2, dim2=-1).sum(-1) - 1
            ) / 2
            deg = torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).masked_fill(~valid, 999.0)
            uv = pad_cat([x["obj_uv"] for x in t], 1, 0.0)  # at the rotation's nearest label
            nearest = deg.argmin(-1, keepdim=True)
            px = (out.part_uv[:, None] - uv).norm(dim=-1).gather(1, nearest)
            # with a close-up, the second look's own point too
            second = project(poses.points(face, end, yaw), poses.K)
            second_px = (second[:, None] - uv).norm(dim=-1).gather(1, nearest)
            same_face = valid & (label_face == face[:, None])
            _, second_face, _, _ = dataclasses.replace(poses, faces=None).answer()
            second_face_right = (valid & (label_face == second_face[:, None])).any(-1)
            d = label_yaw - yaw[:, None]
            yaw_err = (
                torch.rad2deg(torch.atan2(d.sin(), d.cos())).abs().masked_fill(~same_face, 999)
            )
            yaw_err = yaw_err.min(-1).values
            height = thickness(batch, cfg.depth_scale)
            for k in torch.nonzero(valid.any(-1))[:, 0].tolist():
                rows.append(
                    (
                        float(deg[k].min()),
                        bool(same_face[k].any()),
                        float(yaw_err[k]),
                        int(valid[k].sum()),
                        float(height[k]),
                        float(px[k, 0]),
                        float(second_px[k, 0]),
                        bool(second_face_right[k]),
                    )
                )
    x = np.array(rows)
    rot, face_right, yaw_err, equivalents, height, px, second_px, second_face = x.T
    face_right = face_right.astype(bool)
    near = rot <= 30
    report = {
        "parts": len(x),
        "rot_deg_median": float(np.median(rot)),
        "rot_within_30": float((rot <= 30).mean()),
        "face_right": float(face_right.mean()),
        "second_look_face_right": float(second_face.mean()),
        "given_face_end_reversed": float((yaw_err[face_right] > 150).mean()),
        "given_face_within_30": float((rot[face_right] <= 30).mean()),
        "no_symmetry_within_30": float((rot[equivalents == 1] <= 30).mean()),
        "symmetry_within_30": float((rot[equivalents > 1] <= 30).mean()),
        # the attach point at the label nearest in rotation, px at the model's input size:
        # with the rotation within 30 degrees it is the regression's error, not the class's
        "attach_px_median": float(np.median(px)),
        "attach_px_median_rot_within_30": float(np.median(px[near])),
        "attach_px_median_rot_over_30": float(np.median(px[~near])),
        "second_look_attach_px_median_rot_within_30": float(np.median(second_px[near])),
        "face_right_by_thickness_m": {
            f"{lo}-{hi}": float(face_right[(height >= lo) & (height < hi)].mean())
            for lo, hi in itertools.pairwise(THICKNESS)
        },
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
