"""Where a training step of the table-frame model goes: forward, backward + AdamW, and of the
forward the top-down maps (`model/table.py`'s `top_down`, which has no weights).

    .venv/bin/python bench/geometry/step_split.py --shards /work/runs/v3/train \
        [--table-width 16] [--table-cells 96]

Batches of real shards (the maps' cost depends on the images), one thread, the first step
left out as warm-up. Run it twice at two commits, or with two widths, on the same machine.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import torch
from tcmodel.config import model_config
from tcmodel.data import ShardDataset, collate
from tcmodel.model import TCGRCNN, table_geometry


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--shards", required=True)
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--table-width", type=int, default=32)
    p.add_argument("--table-cells", type=int, default=48)
    a = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = model_config("tc-grcnn-sr", "small", table_width=a.table_width, table_cells=a.table_cells)
    model = TCGRCNN(cfg).train()
    opt = torch.optim.AdamW(model.parameters(), 1e-3)
    data = ShardDataset(
        a.shards, cfg.input_size, cfg.depth_scale, seed=0, holes_on_table=cfg.holes_on_table
    )
    loader = torch.utils.data.DataLoader(data, batch_size=a.batch, collate_fn=collate)
    batches = list(itertools.islice(iter(loader), a.steps + 1))

    maps = {"seconds": 0.0, "crops": 0}
    top_down = table_geometry.top_down

    def timed(*args, **kwargs):
        start = time.perf_counter()
        out = top_down(*args, **kwargs)
        maps["seconds"] += time.perf_counter() - start
        maps["crops"] += len(out)
        return out

    table_geometry.top_down = timed
    forward = backward = 0.0
    for i, b in enumerate(batches):
        if i == 1:  # the first step warms up
            forward = backward = maps["seconds"] = maps["crops"] = 0
        start = time.perf_counter()
        loss = sum(model(b.tool, b.parts, b.targets, views=b.views).losses.values())
        middle = time.perf_counter()
        opt.zero_grad()
        loss.backward()
        opt.step()
        forward += middle - start
        backward += time.perf_counter() - middle
    n = len(batches) - 1
    print(
        json.dumps(
            {
                "table_width": a.table_width,
                "table_cells": a.table_cells,
                "batch": a.batch,
                "steps": n,
                "step_s": round((forward + backward) / n, 3),
                "forward_s": round(forward / n, 3),
                "backward_and_step_s": round(backward / n, 3),
                "maps_s": round(maps["seconds"] / n, 3),
                "crops_per_step": maps["crops"] / n,
            }
        )
    )


if __name__ == "__main__":
    main()
