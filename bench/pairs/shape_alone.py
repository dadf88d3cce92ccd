"""Train the table-frame geometry branch and a shape-pair scorer on it alone (no trunk, no
detector), on ground-truth boxes, and report how often the top pair is the target on held-out
samples: can the parts' metric shapes alone choose the pair?

    .venv/bin/python bench/pairs/shape_alone.py --train /work/runs/geo/train \
        --test /work/runs/geo/test --steps 1500 [--no-geometry]
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import torch
from tcmodel.config import model_config
from tcmodel.data import ShardDataset, collate
from tcmodel.model.losses import Criterion, fitness_loss
from tcmodel.model.pairs import enumerate_pairs, segment_log_softmax
from tcmodel.model.shape_pairs import ShapePairs
from tcmodel.model.table_geometry import TableGeometry
from tcmodel.model.targets import jitter_boxes
from tcmodel.model.tcgrcnn import GEOMETRY_WEIGHTS


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--train", required=True)
    p.add_argument("--test", required=True)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--test-samples", type=int, default=496)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-geometry", action="store_true", help="train on the fitness loss only")
    a = p.parse_args()
    torch.manual_seed(a.seed)
    torch.set_num_threads(1)
    cfg = model_config("tc-grcnn-sr", "small", pair_size=False, pair_family=False)  # shape alone
    branch, scorer = TableGeometry(cfg), ShapePairs(256)
    criterion = Criterion(**GEOMETRY_WEIGHTS)
    params = [*branch.parameters(), *scorer.parameters()]
    opt = torch.optim.AdamW(params, lr=a.lr)

    def scores(batch, tool_boxes, part_boxes):
        objects = branch(batch.tool, batch.parts, tool_boxes, part_boxes, batch.views)
        counts = [len(b) for b in part_boxes]
        pairs, owner = enumerate_pairs(counts)
        parts, tool = objects.part_poses, objects.tool_poses
        logits = scorer(parts.embedding, tool.embedding, pairs, owner, counts)
        return objects, segment_log_softmax(logits, owner), owner, counts

    def target_rows(batch, counts):
        first = torch.tensor([0, *[c * (c - 1) // 2 for c in counts]]).cumsum(0)[:-1]
        return first + torch.stack([t["target"] for t in batch.targets])

    data = ShardDataset(
        a.train, cfg.input_size, cfg.depth_scale, seed=a.seed, holes_on_table=cfg.holes_on_table
    )
    stream = iter(torch.utils.data.DataLoader(data, batch_size=a.batch, collate_fn=collate))
    start = time.monotonic()
    for step in range(1, a.steps + 1):
        batch = next(stream)
        size = cfg.input_size
        tool_boxes = [jitter_boxes(t["tool_box"], cfg.box_jitter, size) for t in batch.targets]
        part_boxes = [jitter_boxes(t["part_boxes"], cfg.box_jitter, size) for t in batch.targets]
        objects, log_p, owner, counts = scores(batch, tool_boxes, part_boxes)
        fit = fitness_loss(log_p, target_rows(batch, counts))
        loss = fit
        if not a.no_geometry:
            attach, rot = criterion.object_losses(objects, batch.targets)
            loss = loss + GEOMETRY_WEIGHTS["attach"] * attach + GEOMETRY_WEIGHTS["quaternion"] * rot
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 50 == 0:
            print(
                f"step {step} t {time.monotonic() - start:.0f}s fitness {fit.item():.3f}",
                flush=True,
            )
    minutes = (time.monotonic() - start) / 60
    branch.eval()
    scorer.eval()
    test = ShardDataset(
        a.test, cfg.input_size, cfg.depth_scale, shuffle=False, epochs=1,
        holes_on_table=cfg.holes_on_table,
    )  # fmt: skip
    right, total, chance = 0, 0, 0.0
    with torch.no_grad():
        for batch in itertools.islice(
            torch.utils.data.DataLoader(test, batch_size=8, collate_fn=collate),
            a.test_samples // 8,
        ):
            tool_boxes = [t["tool_box"] for t in batch.targets]
            part_boxes = [t["part_boxes"] for t in batch.targets]
            _, log_p, owner, counts = scores(batch, tool_boxes, part_boxes)
            rows = target_rows(batch, counts)
            for s, row in enumerate(rows.tolist()):
                mine = (owner == s).nonzero()[:, 0]
                right += int(mine[log_p[mine].argmax()]) == row
                chance += 1 / len(mine)
                total += 1
    print(
        json.dumps(
            {
                "steps": a.steps,
                "minutes": round(minutes, 1),
                "samples": total,
                "ats_gt_boxes": right / total,
                "chance": chance / total,
                "geometry_losses": not a.no_geometry,
            }
        )
    )


if __name__ == "__main__":
    main()
