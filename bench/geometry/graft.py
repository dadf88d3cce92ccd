"""A whole-model checkpoint from a trained model and a geometry branch trained alone
(branch_alone.py --out): the model's trunk, detector, pair features, relation and fitness head,
and the branch in place of its attach and quaternion heads (or of its own branch). The branch
shares no weight with the rest of the model, so this is the whole model with a branch trained
for longer, or apart.

    .venv/bin/python bench/geometry/graft.py --base datasets/checkpoints/default/model.pt \
        --branch runs/branch.pt --out runs/grafted.pt [--geometry table|crop]
"""

from __future__ import annotations

import argparse

import torch
from tcmodel.checkpoint import (
    TRAINING_RECORD,
    build_model,
    read_checkpoint,
    save_checkpoint,
)
from tcmodel.config import ModelConfig


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--base", required=True, help="a tcmodel checkpoint (its heads are dropped)")
    p.add_argument("--branch", required=True, help="a geometry branch's state dict")
    p.add_argument("--geometry", default="table", choices=["table", "crop"])
    p.add_argument(
        "--table-refine", type=float, default=None, help="the branch's close-up side, if it has one"
    )
    p.add_argument("--note", default="", help="how the branch was trained, kept in the file")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    base = read_checkpoint(a.base)
    config = {**base["model_config"], "geometry": a.geometry}
    if a.table_refine is not None:
        config["table_refine"] = a.table_refine
    ModelConfig.from_dict(config)  # refuse a config the model cannot be built with
    weights = {
        k: v.float()
        for k, v in base["model"].items()
        if not k.startswith(("heads.attach.", "heads.quaternion.", "geometry."))
    }
    branch = torch.load(a.branch, map_location="cpu", weights_only=True)
    weights.update({f"geometry.{k}": v for k, v in branch.items()})
    # the base's training record, and what was put in its place, for `tcmodel export`'s .json
    record = {k: base[k] for k in TRAINING_RECORD if k in base}
    record["grafted"] = {"branch": a.branch, "how": a.note} if a.note else {"branch": a.branch}
    save_checkpoint(a.out, {"model_config": config, "model": weights, **record})
    build_model(read_checkpoint(a.out))  # every weight in place, none left over
    print(a.out)


if __name__ == "__main__":
    main()
