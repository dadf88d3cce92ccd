"""What could choose the pair better than the shipped model does, on the labels' boxes? The
whole model runs once per sample (`cache`); small probes are then fitted on the cache of one set,
early-stopped on a second and scored on a third (`fit`), each adding its logit to the model's own
(or standing alone with `--alone`), so an idea for the pair costs minutes to measure:

- `size`: the pairs' size term (`model/sizes.py`'s seven numbers per object) trained to the end,
  which `--save` puts into the model;
- `shape`: the pairs' shape term on the second look's hidden vectors, trained to the end;
- `maps`: a CNN trained for the pair alone on each object's second-look height map (turned onto
  its heading), its vectors read by a shape term: does the map hold more of what chooses the pair
  than the pose-trained vectors do;
- `posed`: the size term reading the branch's probability of each face down beside the seven
  sizes, so that it can tell a part's height from its width whichever way it lies;
- `composed`: the size term with the pair's sums (a + b - tool of lengths, areas, volumes) and
  its parts' difference of width given to its score;
- `family`: the pairs' family term (`model/families.py`): each object's tool family learned
  from the labels' (the cache's `*_family`) on its vector and sizes, and a pair's logit from
  whether its parts are of the tool's family, which `--save` puts into the model;
- `fitness`: a change to the model's fitness head (linear on each pair's vector, from zero),
  fitted with the size term (`size+fitness`): the head was trained for fewer passes than its
  samples hold; `--save` adds it to the head.

`fit --pair-loss` picks what the probe is trained by: `target` (the model's own loss, a softmax
over all of a sample's pairs with the target as the class), `sampled` (the same softmax over the
target, the runner-up construction and the `--hard-negatives` highest-scored other pairs: the
mixed pair sampling of issue 13) or `graded` (a cross-entropy to every construction, weighted
by exp(fitness / `--graded-temperature`): the labels' ranking of the runners-up, not only the
winner). Both need a cache that holds each pair's fitness.

    .venv/bin/python bench/pairs/pair_probe.py cache --ckpt C --shards S --limit N --out F.npz
    .venv/bin/python bench/pairs/pair_probe.py fit --train A.npz --val B.npz --test C.npz \
        --probe size|shape|maps|posed|composed|family|size+family|size+fitness|none [--alone] \
        [--seed S] [--pair-loss target|sampled|graded]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy import stats
from tcmodel.checkpoint import read_checkpoint, save_with_record
from tcmodel.config import FAMILY_NAMES
from tcmodel.data import family_index
from tcmodel.model.families import FamilyPairs, family_loss, same_family
from tcmodel.model.geometry import CropNet
from tcmodel.model.pairs import enumerate_pairs, pair_rows, segment_log_softmax
from tcmodel.model.shape_pairs import ShapePairs
from tcmodel.model.sizes import SIZE_DIM
from tcmodel.model.tcgrcnn import SHAPE_DIM, SIZE_HIDDEN
from tcmodel.predict import load

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))
from realign import with_terms
from relative_look import recorded_maps, to_crop
from two_stage import cache_and_fit, on_labels_boxes

FIXED = ("levels",)  # the model's, the same in every cache


def cache(a) -> None:
    predictor = load(a.ckpt)
    model = predictor.model
    model.geometry.measure = True  # the size term's numbers, whether or not the model has one
    maps = recorded_maps(model.geometry)
    seen: list[torch.Tensor] = []  # what the fitness head reads, one vector per pair
    model.heads.fitness.register_forward_hook(lambda _m, x, _y: seen.append(x[0]))
    objects = ("map", "emb", "size", "face")
    rows: dict[str, list] = {
        k: []
        for k in (
            "counts",
            "target",
            "logit",
            "fitness",
            "pair_feat",
            "tool_family",
            "part_family",
            *(f"{r}_{o}" for r in ("tool", "part") for o in objects),
        )
    }
    families = predictor.cfg.families
    for _, s, out, order in on_labels_boxes(predictor, a.shards, a.limit):
        poses, tool = out.objects.part_poses, out.objects.tool_poses
        rows["counts"].append(len(s.parts))
        rows["target"].append(sorted(order))
        rows["logit"].extend(out.logits.numpy())
        rows["fitness"].extend(pair_fitness(s))
        rows["pair_feat"].extend(seen.pop().numpy())
        rows["tool_map"].append(to_crop(maps["tool"])[0])
        rows["tool_emb"].append(tool.embedding[0].numpy())
        rows["tool_size"].append(tool.sizes[0].numpy())
        rows["part_map"].extend(to_crop(maps["parts"]))
        rows["part_emb"].extend(poses.embedding.numpy())
        rows["part_size"].extend(poses.sizes.numpy())
        rows["tool_face"].append(face_probabilities(tool.logits)[0].numpy())
        rows["part_face"].extend(face_probabilities(poses.logits).numpy())
        rows["tool_family"].extend(family_index([s.tool.family], families).numpy())
        rows["part_family"].extend(family_index([p.family for p in s.parts], families).numpy())
    arrays = {k: np.asarray(v) for k, v in rows.items()}
    arrays["levels"] = model.geometry.levels.numpy()
    for k in ("tool_map", "part_map", "tool_emb", "part_emb", "pair_feat"):
        arrays[k] = arrays[k].astype(np.float16)
    arrays["fitness"] = arrays["fitness"].astype(np.float32)
    np.savez_compressed(a.out, **arrays)


def pair_fitness(sample) -> list[float]:
    """The labels' fitness of each pair of the sample's parts, in the model's order of pairs
    (`enumerate_pairs`, the parts in the sample's order, as `on_labels_boxes` gives them)."""
    pairs, _ = enumerate_pairs([len(sample.parts)])
    index = [p.index for p in sample.parts]
    return [sample.pair(index[i], index[j]).fitness for i, j in pairs.tolist()]


def face_probabilities(logits: torch.Tensor) -> torch.Tensor:
    """(N, 6, 2) face-down x end logits -> (N, 6) the branch's probability of each face down."""
    return logits.flatten(1).softmax(1).view_as(logits).sum(2)


def top_right(
    logits: torch.Tensor, owner: torch.Tensor, right: torch.Tensor, n: int, above: float = 0.0
) -> int:
    """How many of n samples have the target as their top pair (with a softmax above `above`)."""
    top = top_pairs(logits, owner, n) & (segment_log_softmax(logits, owner).exp() > above)
    return int(top[right].sum())


def top_pairs(scores: torch.Tensor, owner: torch.Tensor, n: int) -> torch.Tensor:
    """(P,) whether each pair has the highest score of the n samples' pairs in its sample."""
    best = torch.full((n,), -torch.inf).scatter_reduce(0, owner, scores.detach(), reduce="amax")
    return scores == best[owner]


class Set:
    """One cache, or several (comma-separated paths) end to end, as tensors, with its pairs
    enumerated as the model does."""

    def __init__(self, paths: str) -> None:
        caches = [np.load(p) for p in paths.split(",")]
        z = {k: np.concatenate([c[k] for c in caches]) for k in caches[0] if k not in FIXED}
        z |= {k: caches[0][k] for k in FIXED}
        self.counts = z["counts"].tolist()
        pairs, self.owner = enumerate_pairs(self.counts)
        self.rows = pair_rows(pairs, self.owner, self.counts)  # each pair's two rows of parts
        self.first = torch.tensor([0, *self.counts]).cumsum(0)[:-1]  # each sample's first part
        target = torch.as_tensor(z["target"]) + self.first[:, None]
        self.right = (self.rows[:, None, :] == target[self.owner][:, :, None]).any(1).all(1)
        self.logit = torch.as_tensor(z["logit"]).float()
        self.fitness = torch.as_tensor(z["fitness"]).float() if "fitness" in z else None
        self.levels = torch.as_tensor(z["levels"]).float()
        objects = [f"{r}_{o}" for r in ("tool", "part") for o in ("map", "emb", "size", "face")]
        self.tensors = {  # older caches have no pair_feat or face
            k: torch.as_tensor(z[k]).float() for k in (*objects, "pair_feat") if k in z
        }
        for r in ("tool", "part"):
            if f"{r}_face" in self.tensors:  # the sizes and the face down together
                self.tensors[f"{r}_posed"] = torch.cat(
                    [self.tensors[f"{r}_size"], self.tensors[f"{r}_face"]], 1
                )
        for r in ("tool", "part"):  # each object's family, an index into FAMILY_NAMES
            if f"{r}_family" in z:
                self.tensors[f"{r}_family"] = torch.as_tensor(z[f"{r}_family"]).long()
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


# how the seven sizes scale with their object: five lengths, an area, a volume
SIZE_POWERS = (1, 1, 1, 1, 1, 2, 3)


FACES = 6  # the branch's faces down, whose probabilities `posed` reads beside the sizes
LOG_FLOOR = 0.01  # of each size's unit (1 mm, 1 cm^2, 1 cm^3): log(0) is not a size


class SizeProbe(ShapePairs):
    """The size term, trained on each sample's objects scaled together by exp(U(-jitter,
    jitter)), each number by its power of the factor: the fitness does not change, so the term
    is asked how the sizes compare, not which sizes the training samples had; with `log` it reads
    the sizes' logarithms, in which a ratio is a difference; with `sorted_extents` its length,
    width and height sorted, the same whichever face the object lies on. Measured, not shipped
    (docs/model.md, "The pairs' size term")."""

    def __init__(self, hidden: int, jitter: float, log: bool, sorted_extents: bool) -> None:
        super().__init__(SIZE_DIM, hidden)
        self.jitter, self.log, self.sorted_extents = jitter, log, sorted_extents

    def forward(self, parts, tool, pairs, owner, counts):
        if self.training and self.jitter > 0:
            log_scale = (torch.rand(len(counts), 1) * 2 - 1) * self.jitter
            factor = (log_scale * torch.tensor(SIZE_POWERS)).exp()
            parts = parts * factor.repeat_interleave(torch.tensor(counts), 0)
            tool = tool * factor
        if self.sorted_extents:  # along, across, highest: numbers 0 to 2
            parts, tool = (
                torch.cat([x[:, :3].sort(1, descending=True).values, x[:, 3:]], 1)
                for x in (parts, tool)
            )
        if self.log:
            parts, tool = (parts + LOG_FLOOR).log(), (tool + LOG_FLOOR).log()
        return super().forward(parts, tool, pairs, owner, counts)


class ComposedSizes(ShapePairs):
    """The size term with the pair's composition given to its score beside the three objects:
    the two parts' lengths, areas and volumes summed less the tool's, and the parts' difference
    of width, the same in both orders."""

    def __init__(self, hidden: int) -> None:
        super().__init__(SIZE_DIM, hidden)
        self.score[0] = torch.nn.Linear(3 * hidden + 4, hidden)

    def forward(self, parts, tool, pairs, owner, counts):
        rows = pair_rows(pairs, owner, counts)
        pa, pb = parts[rows].unbind(1)
        t_raw = tool[owner]
        summed = (pa + pb - t_raw)[:, [0, 5, 6]]  # length, area, volume
        composed = torch.cat([summed, (pa[:, 1:2] - pb[:, 1:2]).abs()], 1)
        a, b = self.part(parts)[rows].unbind(1)
        t = self.tool(tool)[owner]
        orders = [self.score(torch.cat([x, y, t, composed], -1)) for x, y in ((a, b), (b, a))]
        return torch.cat(orders, -1).logsumexp(-1)


class FamilyProbe(torch.nn.Module):
    """The pairs' family term (`model/families.py`), with its classifiers' loss on the cached
    objects' families kept for the fit to add to the pair loss."""

    def __init__(self, joint: bool) -> None:
        super().__init__()
        self.term = FamilyPairs(SHAPE_DIM, SIZE_DIM, len(FAMILY_NAMES), detach=not joint)
        self.loss = torch.zeros(())

    def forward(self, part_emb, part_size, tool_emb, tool_size, part_family, tool_family, *pairs):
        logit, part_logits, tool_logits = self.term(
            part_emb, part_size, tool_emb, tool_size, *pairs
        )
        self.loss = family_loss(part_logits, part_family) + family_loss(tool_logits, tool_family)
        return logit


# what the family probe reads, in FamilyProbe.forward's order
FAMILY_ROWS = (
    ("part", "emb"),
    ("part", "size"),
    ("tool", "emb"),
    ("tool", "size"),
    ("part", "family"),
    ("tool", "family"),
)

# a probe's term -> the cache's rows
KINDS = {"size": "size", "shape": "emb", "maps": "map", "posed": "posed", "composed": "size"}


class FitnessChange(torch.nn.Module):
    """A linear change to the fitness head, on each pair's vector (what the head reads): zero
    at first, so the probe starts from the model's own logit; being linear, it adds to the
    head's weights exactly."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.linear = torch.nn.Linear(dim, 1)
        torch.nn.init.zeros_(self.linear.weight)
        torch.nn.init.zeros_(self.linear.bias)

    def forward(self, pair_feat, pairs, owner, counts):
        return self.linear(pair_feat).squeeze(1)


class Terms(torch.nn.Module):
    """The sum of one term per kind, each read from its own rows of the cache."""

    def __init__(self, kinds: list[str], train: Set, a) -> None:
        super().__init__()
        levels, hidden = train.levels, a.hidden
        made = {
            "size": lambda: SizeProbe(hidden, a.scale_jitter, a.size_log, a.sorted_extents),
            "shape": lambda: ShapePairs(SHAPE_DIM, hidden),
            "maps": lambda: MapPairs(levels),
            "fitness": lambda: FitnessChange(train.tensors["pair_feat"].shape[1]),
            "posed": lambda: ShapePairs(SIZE_DIM + FACES, hidden),
            "composed": lambda: ComposedSizes(hidden),
            "family": lambda: FamilyProbe(a.family_joint),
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
        if k in KINDS
    }
    if "fitness" in kinds:
        objects["fitness"] = (d.tensors["pair_feat"][keep],)
    if "family" in kinds:
        rows = {"part": parts, "tool": samples}
        objects["family"] = tuple(d.tensors[f"{r}_{k}"][rows[r]] for r, k in FAMILY_ROWS)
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
    check_rows(kinds, {"train": (a.train, train), "val": (a.val, val), "test": (a.test, test)})
    if a.pair_loss != "target" and train.fitness is None:
        raise SystemExit(
            f"--pair-loss {a.pair_loss}: the --train cache {a.train} has no pairs' fitness; make "
            "it again with today's `cache`"
        )
    net = Terms(kinds, train, a) if kinds else None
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
            fitness = train.fitness[keep] if train.fitness is not None else None
            loss = pair_loss(a, logits, args[2], train.right[keep], fitness) / len(samples)
            loss = loss + sum(t.loss for t in net.terms.values() if isinstance(t, FamilyProbe))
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
    if "family" in net.terms:
        print(f"families, val: {family_accuracy(net.terms['family'].term, val)}")
    if a.scores:  # each pair's logit, to compare or average probes afterwards
        np.savez_compressed(a.scores, val=val_s.numpy(), test=test_s.numpy())
    if a.save:
        save_terms(a, net)


@torch.no_grad()
def family_accuracy(term: FamilyPairs, d: Set) -> str:
    """How often the family term's classifiers name each object's family, and how well each
    part's probability of being of the tool's family ranks the parts that are above those that
    are not (the area under the ROC curve)."""
    term.eval()
    t, p = d.tensors, term.part(d.tensors["part_emb"], d.tensors["part_size"])
    tool = term.tool(t["tool_emb"], t["tool_size"])
    same = same_family(p, tool, d.counts).numpy()
    truth = (t["part_family"] == t["tool_family"][d.part_of]).numpy()
    ranks = stats.rankdata(same)
    n1, n0 = truth.sum(), (~truth).sum()
    auc = (ranks[truth].sum() - n1 * (n1 + 1) / 2) / (n1 * n0)
    return (
        f"parts {(p.argmax(1) == t['part_family']).float().mean():.3f}, tools "
        f"{(tool.argmax(1) == t['tool_family']).float().mean():.3f}, the parts of the tool's "
        f"family ranked above the others: AUC {auc:.3f}"
    )


def pair_loss(
    a, logits: torch.Tensor, owner: torch.Tensor, right: torch.Tensor, fitness: torch.Tensor | None
) -> torch.Tensor:
    """The summed loss of a batch's samples by `--pair-loss` (see the module's docstring)."""
    if a.pair_loss == "graded":
        assert fitness is not None
        n = int(owner.max()) + 1
        best = torch.zeros(n).scatter_reduce(0, owner, fitness, reduce="amax")
        weight = torch.where(
            fitness > 0, ((fitness - best[owner]) / a.graded_temperature).exp(), 0.0
        )
        weight = weight / torch.zeros(n).index_add(0, owner, weight)[owner]
        return -(weight * segment_log_softmax(logits, owner)).sum()
    if a.pair_loss == "sampled":
        assert fitness is not None
        logits = logits.masked_fill(~sampled_pairs(a, logits, owner, right, fitness), -torch.inf)
    return -segment_log_softmax(logits, owner)[right].sum()


def sampled_pairs(
    a, logits: torch.Tensor, owner: torch.Tensor, right: torch.Tensor, fitness: torch.Tensor
) -> torch.Tensor:
    """Which pairs the sampled softmax keeps: the target, the runner-up construction (the
    other pair of the highest fitness above 0) and the `--hard-negatives` other pairs the
    probe scores highest now."""
    n = int(owner.max()) + 1
    other = ~right
    rest = torch.where(other, fitness, 0.0)
    second = torch.zeros(n).scatter_reduce(0, owner, rest, reduce="amax")
    runner_up = other & (fitness > 0) & (fitness == second[owner])
    score = logits.detach()
    same = owner[:, None] == owner[None, :]
    above = (same & other[None, :] & (score[None, :] > score[:, None])).sum(1)
    hard = other & ~runner_up & (above < a.hard_negatives)
    return right | runner_up | hard


def check_rows(kinds: list[str], sets: dict[str, tuple[str, Set]]) -> None:
    """Refuse probes whose rows a cache lacks (made before `cache` stored them), naming it."""
    needs = {
        "fitness": ("pair_feat", "pair vectors"),
        "posed": ("part_posed", "face probabilities"),
        "family": ("part_family", "families"),
    }
    for kind, (row, what) in needs.items():
        for name, (path, d) in sets.items():
            if kind in kinds and row not in d.tensors:
                raise SystemExit(
                    f"--probe {kind}: the --{name} cache {path} has no {what}; make it again "
                    "with today's `cache`"
                )


SAVABLE = {"size": "pair_size", "family": "pair_family", "fitness": None}  # kind -> its flag


def check_save(a) -> None:
    """Refuse a `--save` that could not be the model's terms before fitting, not after."""
    kinds = set(a.probe.split("+"))
    if not kinds <= set(SAVABLE) or kinds == {"fitness"} or a.alone or a.hidden != SIZE_HIDDEN:
        raise SystemExit(
            f"--save: only the size and family probes (with or without the fitness head's "
            f"change), beside the model's logit, of width {SIZE_HIDDEN} are the model's"
        )
    if a.size_log or a.sorted_extents:
        raise SystemExit("--save: the model's size term reads the sizes as they are measured")
    if not a.ckpt:
        raise SystemExit("--save needs --ckpt, the model the caches were made with")
    cfg = read_checkpoint(a.ckpt)["config"]
    for kind in sorted(kinds - {"fitness"}):
        if getattr(cfg, SAVABLE[kind]):
            raise SystemExit(
                f"--save: {a.ckpt} has a {kind} term already, so its cached logits hold it: fit "
                "on the caches of a model without one"
            )


def save_terms(a, net: torch.nn.Module) -> None:
    """The fitted terms put into the model the caches came from: each probe is that model's
    module (`pair_size`, `pair_family`), fed what the model measures, beside its own logit."""
    saved, model = with_terms(
        a.ckpt, pair_size="size" in net.terms, pair_family="family" in net.terms
    )
    if "size" in net.terms:
        model.pair_size.load_state_dict(net.terms["size"].state_dict())
    if "family" in net.terms:
        model.pair_family.load_state_dict(net.terms["family"].term.state_dict())
    if "fitness" in net.terms:
        change = net.terms["fitness"].linear
        with torch.no_grad():
            model.heads.fitness.weight += change.weight
            model.heads.fitness.bias += change.bias
    names = {"size": "the pairs' size term", "family": "the pairs' family term",
             "fitness": "a change to the fitness head"}  # fmt: skip
    save_with_record(
        a.save,
        saved,
        model,
        "size_term" if "family" not in net.terms else "pair_terms",
        f"bench/pairs/pair_probe.py: {' and '.join(names[k] for k in net.terms)} fitted on the "
        f"cached outputs of {a.train}, {a.epochs} epochs of batch {a.batch} at lr {a.lr}, seed "
        f"{a.seed}, early-stopped on {a.val}",
    )
    print(a.save)


def main() -> None:
    ap, _, _, fit_p = cache_and_fit(__doc__)
    fit_p.add_argument(
        "--probe",
        default="size",
        help="none, or the terms to fit, joined by +: size, shape, maps, posed, composed, family, "
        "fitness (e.g. size+family)",
    )
    fit_p.add_argument("--alone", action="store_true", help="the probe's logit alone")
    fit_p.add_argument("--epochs", type=int, default=20)
    fit_p.add_argument("--ckpt", help="with --save: the model the caches were made with")
    fit_p.add_argument(
        "--save", help="the model with the fitted size or family terms as its own -> CKPT"
    )
    fit_p.add_argument("--scores", help="the val and test sets' pair logits -> NPZ")
    fit_p.add_argument(
        "--family-joint",
        action="store_true",
        help="the family probe's classifiers learn from the pair loss too, not only the families",
    )
    fit_p.add_argument(
        "--hidden", type=int, default=SIZE_HIDDEN, help="the size and shape terms' width"
    )
    fit_p.add_argument(
        "--scale-jitter",
        type=float,
        default=0.0,
        help="the size term trained on each sample's objects scaled together by exp(U(-j, j))",
    )
    fit_p.add_argument(
        "--size-log", action="store_true", help="the size term reads the sizes' logarithms"
    )
    fit_p.add_argument(
        "--sorted-extents",
        action="store_true",
        help="the size term reads each object's length, width and height sorted",
    )
    fit_p.add_argument(
        "--pair-loss",
        choices=("target", "sampled", "graded"),
        default="target",
        help="the probe's training loss (see above); sampled and graded need the pairs' fitness",
    )
    fit_p.add_argument(
        "--hard-negatives", type=int, default=3, help="with --pair-loss sampled: how many"
    )
    fit_p.add_argument(
        "--graded-temperature",
        type=float,
        default=0.05,
        help="with --pair-loss graded: the fitness difference that weighs e times less",
    )
    fit_p.add_argument("--batch", type=int, default=32)
    fit_p.add_argument("--lr", type=float, default=1e-3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    {"cache": cache, "fit": fit}[a.command](a)


if __name__ == "__main__":
    main()
