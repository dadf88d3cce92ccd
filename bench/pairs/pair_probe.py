"""What could choose the pair better than the shipped model does, on the labels' boxes? The
whole model runs once per sample (`cache`); small probes are then fitted on the cache of one set,
early-stopped on a second and scored on a third (`fit`), each adding its logit to the model's own
(or standing alone with `--alone`), so an idea for the pair costs minutes to measure:

- `size`: the pairs' size term (`model/sizes.py`'s seven numbers per object) trained to the end,
  which `--save` puts into the model;
- `shape`: the pairs' shape term on the second look's hidden vectors, trained to the end;
- `maps`: a CNN trained for the pair alone on each object's second-look height map (turned onto
  its heading), its vectors read by a shape term: does the map hold more of what chooses the pair
  than the pose-trained vectors do.

    .venv/bin/python bench/pairs/pair_probe.py cache --ckpt C --shards S --limit N --out F.npz
    .venv/bin/python bench/pairs/pair_probe.py fit --train A.npz --val B.npz --test C.npz \
        --probe size|shape|maps|size+maps|none [--alone] [--seed S]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
from tcmodel.checkpoint import read_checkpoint
from tcmodel.model.geometry import CropNet
from tcmodel.model.pairs import enumerate_pairs, pair_rows, segment_log_softmax
from tcmodel.model.shape_pairs import ShapePairs
from tcmodel.model.sizes import SIZE_DIM
from tcmodel.model.tcgrcnn import SHAPE_DIM, SIZE_HIDDEN
from tcmodel.predict import load

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))
from realign import save_with_record, with_pair_size
from relative_look import recorded_maps, to_crop
from two_stage import cache_and_fit, on_labels_boxes

FIXED = ("levels",)  # the model's, the same in every cache


def cache(a) -> None:
    predictor = load(a.ckpt)
    model = predictor.model
    model.geometry.measure = True  # the size term's numbers, whether or not the model has one
    maps = recorded_maps(model.geometry)
    objects = ("map", "emb", "size")
    rows: dict[str, list] = {
        k: []
        for k in (
            "counts",
            "target",
            "logit",
            *(f"{r}_{o}" for r in ("tool", "part") for o in objects),
        )
    }
    for _, s, out, order in on_labels_boxes(predictor, a.shards, a.limit):
        poses, tool = out.objects.part_poses, out.objects.tool_poses
        rows["counts"].append(len(s.parts))
        rows["target"].append(sorted(order))
        rows["logit"].extend(out.logits.numpy())
        rows["tool_map"].append(to_crop(maps["tool"])[0])
        rows["tool_emb"].append(tool.embedding[0].numpy())
        rows["tool_size"].append(tool.sizes[0].numpy())
        rows["part_map"].extend(to_crop(maps["parts"]))
        rows["part_emb"].extend(poses.embedding.numpy())
        rows["part_size"].extend(poses.sizes.numpy())
    arrays = {k: np.asarray(v) for k, v in rows.items()}
    arrays["levels"] = model.geometry.levels.numpy()
    for k in ("tool_map", "part_map", "tool_emb", "part_emb"):
        arrays[k] = arrays[k].astype(np.float16)
    np.savez_compressed(a.out, **arrays)


def top_right(
    logits: torch.Tensor, owner: torch.Tensor, right: torch.Tensor, n: int, above: float = 0.0
) -> int:
    """How many of n samples have the target as their top pair (with a softmax above `above`)."""
    best = torch.full((n,), -torch.inf).scatter_reduce(0, owner, logits.detach(), reduce="amax")
    top = (logits == best[owner]) & (segment_log_softmax(logits, owner).exp() > above)
    return int(top[right].sum())


class Set:
    """One cache, or several (comma-separated paths) end to end, as tensors, with its pairs
    enumerated as the model does."""

    def __init__(self, paths: str) -> None:
        caches = [np.load(p) for p in paths.split(",")]
        z = {k: np.concatenate([c[k] for c in caches]) for k in caches[0] if k not in FIXED}
        z |= {k: caches[0][k] for k in FIXED}
        self.counts = z["counts"].tolist()
        pairs, self.owner = enumerate_pairs(self.counts)
        rows = pair_rows(pairs, self.owner, self.counts)
        first = torch.tensor([0, *self.counts]).cumsum(0)[:-1]
        target = torch.as_tensor(z["target"]) + first[:, None]
        self.right = (rows[:, None, :] == target[self.owner][:, :, None]).any(1).all(1)
        self.logit = torch.as_tensor(z["logit"]).float()
        self.levels = torch.as_tensor(z["levels"]).float()
        self.tensors = {
            k: torch.as_tensor(z[k]).float()
            for k in ("tool_map", "tool_emb", "tool_size", "part_map", "part_emb", "part_size")
        }
        self.part_of = torch.repeat_interleave(
            torch.arange(len(self.counts)), torch.tensor(self.counts)
        )

    def ats(self, logits: torch.Tensor, above: float = 0.0) -> float:
        """Share of samples whose top pair is the target (ATS-T: with a softmax above `above`)."""
        return top_right(logits, self.owner, self.right, len(self.counts), above) / len(self.counts)

    def report(self, logits: torch.Tensor) -> str:
        return f"{self.ats(logits):.3f} (ATS-T(0.9) {self.ats(logits, 0.9):.3f})"


class MapPairs(torch.nn.Module):
    """Each object's heading-aligned height map -> a vector (one CNN for parts, one for the
    tool), read by a shape term."""

    def __init__(self, levels: torch.Tensor, width: int = 16, dim: int = 64) -> None:
        super().__init__()
        self.register_buffer("levels", levels.view(1, -1, 1, 1))
        channels = 1 + len(levels)
        self.part = CropNet(dim, "group", width, 128, channels)
        self.tool = CropNet(dim, "group", width, 128, channels)
        self.pair = ShapePairs(dim, 64)

    def encode(self, net: CropNet, maps: torch.Tensor) -> torch.Tensor:
        maps = maps[:, None]
        return net(torch.cat([maps, (maps > self.levels).to(maps)], 1))

    def forward(self, part_maps, tool_maps, pairs, owner, counts):
        return self.pair(
            self.encode(self.part, part_maps),
            self.encode(self.tool, tool_maps),
            pairs,
            owner,
            counts,
        )


KINDS = {"size": "size", "shape": "emb", "maps": "map"}  # a probe's term -> the cache's rows


class Terms(torch.nn.Module):
    """The sum of one term per kind, each read from its own rows of the cache."""

    def __init__(self, kinds: list[str], levels: torch.Tensor, hidden: int) -> None:
        super().__init__()
        made = {
            "size": lambda: ShapePairs(SIZE_DIM, hidden),
            "shape": lambda: ShapePairs(SHAPE_DIM, hidden),
            "maps": lambda: MapPairs(levels),
        }
        self.terms = torch.nn.ModuleDict({k: made[k]() for k in kinds})

    def forward(self, objects: dict, pairs, owner, counts) -> torch.Tensor:
        return sum(t(*objects[k], pairs, owner, counts) for k, t in self.terms.items())


def inputs(kinds: list[str], d: Set, samples: torch.Tensor) -> tuple:
    """The probe's inputs for a batch of samples (each kind's part and tool rows, the batch's
    pairs) and which of the set's pairs they are."""
    keep = torch.isin(d.owner, samples)
    parts = torch.isin(d.part_of, samples)
    counts = [d.counts[int(i)] for i in samples]
    pairs, owner = enumerate_pairs(counts)
    objects = {
        k: (d.tensors[f"part_{KINDS[k]}"][parts], d.tensors[f"tool_{KINDS[k]}"][samples])
        for k in kinds
    }
    return (objects, pairs, owner, counts), keep


def scores(net, kinds: list[str], d: Set, alone: bool, batch: int = 256) -> torch.Tensor:
    base = torch.zeros_like(d.logit) if alone else d.logit.clone()
    if net is None:
        return base
    net.eval()
    with torch.no_grad():
        for start in range(0, len(d.counts), batch):
            samples = torch.arange(start, min(start + batch, len(d.counts)))
            args, keep = inputs(kinds, d, samples)
            base[keep] += net(*args)
    return base


def fit(a) -> None:
    if a.save:
        check_save(a)
    torch.manual_seed(a.seed)
    train, val, test = Set(a.train), Set(a.val), Set(a.test)
    kinds = [] if a.probe == "none" else a.probe.split("+")
    net = Terms(kinds, train.levels, a.hidden) if kinds else None
    print(f"the model alone: train {train.report(train.logit)} val {val.report(val.logit)} "
          f"test {test.report(test.logit)}")  # fmt: skip
    if net is None:
        return
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=1e-4)
    best, best_state = -1.0, None
    start = time.monotonic()
    for epoch in range(a.epochs):
        net.train()
        order, hits = torch.randperm(len(train.counts)), 0
        for k in range(0, len(order), a.batch):
            samples = order[k : k + a.batch].sort().values
            args, keep = inputs(kinds, train, samples)
            base = torch.zeros(int(keep.sum())) if a.alone else train.logit[keep]
            logits = base + net(*args)
            logp = segment_log_softmax(logits, args[2])
            loss = -logp[train.right[keep]].sum() / len(samples)
            hits += top_right(logits, args[2], train.right[keep], len(samples))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        v = val.ats(scores(net, kinds, val, a.alone))
        took = time.monotonic() - start
        print(
            f"epoch {epoch + 1} ({took:.0f} s) running train {hits / len(order):.3f} val {v:.3f}",
            flush=True,
        )
        if v > best:
            best, best_state = v, {k: t.clone() for k, t in net.state_dict().items()}
    net.load_state_dict(best_state)
    name = f"{a.probe}{' alone' if a.alone else ''}"
    val_s, test_s = (scores(net, kinds, d, a.alone) for d in (val, test))
    print(f"{name}: val {val.report(val_s)} test {test.report(test_s)}")
    if a.save:
        save_size_term(a, net)


def check_save(a) -> None:
    """Refuse a `--save` that could not be the model's term before fitting, not after."""
    if a.probe != "size" or a.alone or a.hidden != SIZE_HIDDEN:
        raise SystemExit(
            f"--save: only the size probe, beside the model's logit, of width {SIZE_HIDDEN} "
            "is the model's term"
        )
    if not a.ckpt:
        raise SystemExit("--save needs --ckpt, the model the caches were made with")
    if read_checkpoint(a.ckpt)["config"].pair_size:
        raise SystemExit(
            f"--save: {a.ckpt} has a size term already, so its cached logits hold it: fit on the "
            "caches of a model without one"
        )


def save_size_term(a, net: torch.nn.Module) -> None:
    """The fitted size term put into the model the caches came from, as its `pair_size`: the
    probe is that module, fed the sizes the model measures, beside the model's own logit."""
    saved, model = with_pair_size(a.ckpt, pair_size=True)
    model.pair_size.load_state_dict(net.terms["size"].state_dict())
    save_with_record(
        a.save,
        saved,
        model,
        "size_term",
        f"bench/pairs/pair_probe.py: the pairs' size term fitted on the cached outputs of "
        f"{a.train}, {a.epochs} epochs of batch {a.batch} at lr {a.lr}, seed {a.seed}, "
        f"early-stopped on {a.val}",
    )
    print(a.save)


def main() -> None:
    ap, _, _, fit_p = cache_and_fit(__doc__)
    fit_p.add_argument(
        "--probe",
        default="size",
        help="none, or the terms to fit, joined by +: size, shape, maps (e.g. size+maps)",
    )
    fit_p.add_argument("--alone", action="store_true", help="the probe's logit alone")
    fit_p.add_argument("--epochs", type=int, default=20)
    fit_p.add_argument("--ckpt", help="with --save: the model the caches were made with")
    fit_p.add_argument("--save", help="the model with the fitted size term as its own -> CKPT")
    fit_p.add_argument(
        "--hidden", type=int, default=SIZE_HIDDEN, help="the size and shape terms' width"
    )
    fit_p.add_argument("--batch", type=int, default=32)
    fit_p.add_argument("--lr", type=float, default=1e-3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    {"cache": cache, "fit": fit}[a.command](a)


if __name__ == "__main__":
    main()
