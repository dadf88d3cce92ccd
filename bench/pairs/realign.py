"""Train only the pair's fitness (the pairs' shape term and the fitness head) of a whole model,
everything else frozen: after its geometry branch was trained on alone and grafted, the shape
vectors the shape term reads have moved, and the pair choice with them.

    .venv/bin/python bench/pairs/realign.py --ckpt runs/grafted.pt \
        --train /work/runs/ref3/data/train --steps 1000 --out runs/realigned.pt
"""

from __future__ import annotations

import argparse
import time

import torch
from tcmodel.checkpoint import CheckpointError, read_checkpoint, save_with_record
from tcmodel.data import ShardDataset, collate
from tcmodel.model import TCGRCNN
from tcmodel.refit import with_terms as package_with_terms


def with_terms(path: str, **terms: bool) -> tuple[dict, TCGRCNN]:
    """A whole model's checkpoint and its model, with a new (untrained) module for each pair
    term set true in `terms` (`pair_size=True`, `pair_family=True`) that the checkpoint lacks
    (`tcmodel.refit.with_terms`); the checkpoint's config is the model's."""
    saved = read_checkpoint(path)
    try:
        model = package_with_terms(saved, **terms)
    except CheckpointError as e:
        raise SystemExit(f"{path}: {e}") from None
    if model.cfg is not saved["config"]:  # terms were added
        saved["config"] = model.cfg
        saved["model_config"] = model.cfg.to_dict()
    return saved, model


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--ckpt", required=True, help="a whole model's checkpoint")
    p.add_argument("--train", required=True)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--minutes", type=float, default=float("inf"))
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--pair-size",
        action="store_true",
        help="add the pairs' size term (new, trained here with the rest of the fitness)",
    )
    p.add_argument("--out", required=True)
    a = p.parse_args()
    torch.manual_seed(a.seed)
    torch.set_num_threads(1)
    saved, model = with_terms(a.ckpt, pair_size=a.pair_size)
    cfg = saved["config"]
    model.requires_grad_(False)
    trained = [model.heads, model.pair_shape, *filter(None, [model.pair_size])]
    for module in trained:
        module.requires_grad_(True)
    params = [q for m in trained for q in m.parameters()]
    opt = torch.optim.AdamW(params, lr=a.lr)
    data = ShardDataset(
        a.train, cfg.input_size, cfg.depth_scale, seed=a.seed, holes_on_table=cfg.holes_on_table
    )
    loader = torch.utils.data.DataLoader(data, batch_size=a.batch, collate_fn=collate)
    model.train()
    start, step = time.monotonic(), 0
    for batch in loader:
        out = model(batch.tool, batch.parts, batch.targets, views=batch.views)
        loss = out.losses["fitness"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if step % 50 == 0:
            took = time.monotonic() - start
            print(f"step {step} t {took:.0f}s fitness {float(loss.detach()):.3f}", flush=True)
        if step == a.steps or time.monotonic() - start > 60 * a.minutes:
            break
    terms = "and size terms" if model.pair_size is not None else "term"
    save_with_record(
        a.out,
        saved,
        model,
        "realigned",
        f"bench/pairs/realign.py: the fitness head and the pairs' shape {terms} alone, "
        f"{step} steps of batch {a.batch} at lr {a.lr}, seed {a.seed}, on {a.train}",
    )
    print(a.out, step, "steps")


if __name__ == "__main__":
    main()
