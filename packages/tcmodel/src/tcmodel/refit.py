"""The pairs' size and family terms of a trained model fitted again on its own outputs.

A whole-model run trains the two terms from its first step, while the shape vectors and sizes
they read are still changing, and stops before they have learned what its samples hold. With
the rest of the model frozen, its outputs on the labels' boxes of thousands of training samples
are recorded once (the fitness head's logit of every pair, and every object's shape vector,
sizes and family), and the two terms are fitted anew on that record, an epoch a few seconds,
early-stopped on validation samples: on a 6,000-step TC-GRCNN(SR) they chose the right pair on
72.2 % of 2,000 validation samples against the run's own 66.6 % (docs/model.md, "The two terms
fitted again on the run's outputs"). `tcmodel refit` records, fits and saves the model with them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tcgen import Sample
from torch import Tensor, nn

from .checkpoint import CheckpointError, build_model, read_checkpoint, save_with_record
from .config import REFIT_EPOCHS, ModelConfig
from .data import family_index
from .model.families import family_loss
from .model.pairs import enumerate_pairs, segment_log_softmax, segment_starts
from .model.table_geometry import TableGeometry
from .model.tcgrcnn import TCGRCNN, size_and_family_terms
from .predict import Predictor

CONFIDENT = 0.9  # ATS-T's threshold that the fit reports beside ATS
# samples a forward while recording: on a CPU 8 cost a quarter less a sample than 1, and a sixth
# less than 16, whose activations outgrow the caches (docs/model.md)
RECORD_BATCH = 8


class RefitError(ValueError):
    """A refit that cannot run as asked (a model the terms do not fit, no samples)."""


@dataclass
class Record:
    """A set's outputs of the frozen model on the labels' boxes, samples end to end: `counts`
    parts per sample; per pair (enumerate_pairs' order) the logit without the two terms and
    whether it is the target; per part and per tool the shape vector, sizes and family index."""

    counts: list[int]
    base: Tensor  # (P,)
    right: Tensor  # (P,) bool
    part_emb: Tensor
    part_size: Tensor
    part_family: Tensor
    tool_emb: Tensor
    tool_size: Tensor
    tool_family: Tensor
    pairs: Tensor = field(init=False)  # (P, 2) each pair's parts within its sample
    owner: Tensor = field(init=False)  # (P,) each pair's sample
    pair_start: Tensor = field(init=False)  # (N + 1,) where each sample's pairs begin
    part_start: Tensor = field(init=False)  # (N + 1,) where each sample's parts begin

    def __post_init__(self) -> None:
        self.pairs, self.owner = enumerate_pairs(self.counts)
        self.part_start = segment_starts(torch.tensor(self.counts, dtype=torch.long))
        self.pair_start = segment_starts(torch.bincount(self.owner, minlength=len(self)))

    def __len__(self) -> int:
        return len(self.counts)

    def batch(self, samples: Tensor) -> Record:
        """The record of some samples (indices, in the order they come); it costs what the batch
        holds, not what the record does, so an epoch's time grows with the samples, not their
        square."""
        keep, parts = _rows(self.pair_start, samples), _rows(self.part_start, samples)
        return Record(
            [self.counts[int(i)] for i in samples],
            self.base[keep],
            self.right[keep],
            self.part_emb[parts],
            self.part_size[parts],
            self.part_family[parts],
            self.tool_emb[samples],
            self.tool_size[samples],
            self.tool_family[samples],
        )


class Terms(nn.Module):
    """The two terms summed into a pair logit beside the record's; `loss` keeps the last
    forward's family classifiers' loss."""

    def __init__(self, size: nn.Module, family: nn.Module) -> None:
        super().__init__()
        self.size, self.family = size, family
        self.loss = torch.zeros(())

    @classmethod
    def new(cls, cfg: ModelConfig) -> Terms:
        """Untrained terms, as the model of `cfg` (which has both) builds them."""
        size, family = size_and_family_terms(cfg)
        assert size is not None and family is not None, "a config without both terms"
        return cls(size, family)

    def forward(self, r: Record) -> Tensor:
        size = self.size(r.part_size, r.tool_size, r.pairs, r.owner, r.counts)
        family, part_logits, tool_logits = self.family(
            r.part_emb, r.part_size, r.tool_emb, r.tool_size, r.pairs, r.owner, r.counts
        )
        self.loss = family_loss(part_logits, r.part_family) + family_loss(
            tool_logits, r.tool_family
        )
        return r.base + size + family


def with_terms(ckpt: dict[str, Any], **terms: bool) -> TCGRCNN:
    """The model of a checkpoint read by `read_checkpoint`, in eval mode, with a new (untrained)
    module for each pair term set true in `terms` (`pair_size=True`, `pair_family=True`) that it
    lacks; every other weight is the checkpoint's. `pair_ends=True`, where the model lacks it,
    lengthens the sizes both terms read, so both start anew."""
    cfg: ModelConfig = ckpt["config"]
    new = {k: True for k, on in terms.items() if on and not getattr(cfg, k)}
    if not new:
        return build_model(ckpt)
    model = TCGRCNN(dataclasses.replace(cfg, **new))
    fresh = tuple(f"{n}." for n in new)
    if "pair_ends" in new:
        fresh += ("pair_size.", "pair_family.")
    weights = {k: v for k, v in ckpt["model"].items() if not k.startswith(fresh)}
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if unexpected or any(not k.startswith(fresh) for k in missing):
        raise CheckpointError(
            f"checkpoint weights do not fit its own config with {', '.join(new)}: missing "
            f"{missing[:1]}, unexpected {unexpected[:1]}"
        )
    return model.eval()


def with_both_terms(ckpt: dict[str, Any], ends: bool = False) -> TCGRCNN:
    """The checkpoint's model with both terms (new ones where it has none; with `ends`, reading
    the parts' end sizes too): they read the table-frame geometry branch, so a model without
    one is refused."""
    refuse_without_table_geometry(ckpt["config"])
    return with_terms(ckpt, pair_size=True, pair_family=True, pair_ends=ends)


def refuse_without_table_geometry(cfg: ModelConfig) -> None:
    """The terms, and so their record, read the table-frame geometry branch's vectors."""
    if cfg.geometry != "table":
        raise RefitError(
            f"the pairs' size and family terms read the table-frame geometry branch; this "
            f"{cfg.variant} model's geometry is {cfg.geometry!r}"
        )


@torch.no_grad()
def record(
    model: TCGRCNN, samples: Iterable[Sample], progress: bool = False, batch: int = RECORD_BATCH
) -> Record:
    """The frozen model's outputs on each sample's labelled boxes, its two terms left out, and
    the geometry branch's third looks too where the terms read no end sizes (an eighth of the
    time in a profile); `batch` samples a forward, which changes the outputs only by float
    rounding."""
    if batch < 1:
        raise ValueError(f"a record runs at least one sample a forward; got batch={batch}")
    refuse_without_table_geometry(model.cfg)
    terms = model.pair_size, model.pair_family
    model.pair_size = model.pair_family = None  # the logits without them; the sizes still made
    geometry = model.geometry
    assert isinstance(geometry, TableGeometry)  # as its config says
    looks = geometry.part_face, geometry.part_refine
    if not model.cfg.pair_ends:  # the third looks place the attach point: only the ends read it
        geometry.part_face = geometry.part_refine = None
    predictor = Predictor(model, model.cfg)
    rows: dict[str, list[Tensor]] = {k: [] for k in ("base", "right", "pe", "ps", "te", "ts")}
    counts: list[int] = []
    part_families: list[str] = []
    tool_families: list[str] = []
    try:
        for chunk in _batches(_bar(samples, progress, "record"), batch):
            out = predictor.forward([predictor.prepare_sample(s, gt_boxes=True) for s in chunk])
            parts, tool = out.objects.part_poses, out.objects.tool_poses
            rows["base"].append(out.logits)
            rows["right"].append(is_target(chunk, out.pairs, out.owner))
            rows["pe"].append(parts.embedding)
            rows["ps"].append(parts.sizes)
            rows["te"].append(tool.embedding)
            rows["ts"].append(tool.sizes)
            for s in chunk:
                counts.append(len(s.parts))
                part_families += [p.family for p in s.parts]
                tool_families.append(s.tool.family)
    finally:
        model.pair_size, model.pair_family = terms
        geometry.part_face, geometry.part_refine = looks
    if not counts:
        raise RefitError("no samples to record")
    cat = {k: torch.cat(v) for k, v in rows.items()}
    families = model.cfg.families
    return Record(
        counts,
        cat["base"],
        cat["right"],
        cat["pe"],
        cat["ps"],
        family_index(part_families, families),
        cat["te"],
        cat["ts"],
        family_index(tool_families, families),
    )


@torch.no_grad()
def ats_above(terms: nn.Module | None, r: Record, thresholds: Sequence[float]) -> list[float]:
    """For each threshold, the share of the record's samples whose top pair is the target with
    a softmax above it (0: ATS; ATS-T otherwise) under `terms`, or under the model's logits
    alone (None): one forward for all of them."""
    if terms is not None:
        terms.eval()
    logits = r.base if terms is None else terms(r)
    best = torch.full((len(r),), -math.inf).scatter_reduce(0, r.owner, logits, reduce="amax")
    right_top = (logits == best[r.owner]) & r.right
    scores = segment_log_softmax(logits, r.owner).exp()
    return [float((right_top & (scores > t)).sum()) / len(r) for t in thresholds]


def ats(terms: nn.Module | None, r: Record, above: float = 0.0) -> float:
    """Share of the record's samples whose top pair is the target (with a softmax above
    `above`: ATS-T) under `terms`, or under the model's logits alone (None)."""
    return ats_above(terms, r, [above])[0]


def fit(
    cfg: ModelConfig,
    train: Record,
    val: Record,
    epochs: int = REFIT_EPOCHS,
    batch: int = 32,
    lr: float = 1e-3,
    seed: int = 0,
    start: Terms | None = None,
    progress: bool = False,
    keep_above: float = 0.0,
) -> tuple[Terms, dict[str, Any]]:
    """New terms fitted on `train` (the pair's softmax loss and the family classifiers' loss),
    the epoch of the best validation ATS-T(`keep_above`) kept (0: ATS; 0.9 keeps a later, surer
    epoch where that is what counts); `start` (the model's own terms) is kept instead where no
    epoch beats it on `val`. Returns the terms and the fit's history."""
    check_keep_above(keep_above)
    torch.manual_seed(seed)
    terms = Terms.new(cfg)
    best, best_state, start_ats = -1.0, None, None
    if start is not None:  # one pass for both of its scores
        start_ats, best = ats_above(start, val, [0.0, keep_above])
        best_state = _copy(start.state_dict())
    history: dict[str, Any] = {
        "start_val_ats": start_ats,
        "val_ats_by_epoch": [],
        f"val_ats_t{CONFIDENT}_by_epoch": [],
        "best_epoch": 0,
        "kept_by": f"ATS-T({keep_above:g})" if keep_above else "ATS",
    }
    # fused: one kernel a step for all the terms' tensors, where the loop over them took a sixth
    # of an epoch's time on an Intel Xeon (on an AMD EPYC, within the epochs' noise)
    opt = torch.optim.AdamW(terms.parameters(), lr=lr, weight_decay=1e-4, fused=True)
    for epoch in _bar(range(epochs), progress, "fit"):
        terms.train()
        order = torch.randperm(len(train))
        for k in range(0, len(order), batch):
            r = train.batch(order[k : k + batch].sort().values)
            logits = terms(r)
            loss = -segment_log_softmax(logits, r.owner)[r.right].sum() / len(r) + terms.loss
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        v, sure, score = ats_above(terms, val, [0.0, CONFIDENT, keep_above])
        history["val_ats_by_epoch"].append(v)
        history[f"val_ats_t{CONFIDENT}_by_epoch"].append(sure)
        if score > best:
            best, best_state, history["best_epoch"] = score, _copy(terms.state_dict()), epoch + 1
    if best_state is None:
        raise RefitError("no epochs to fit and no terms of the model's to keep")
    terms.load_state_dict(best_state)
    history["val_ats"], history[f"val_ats_t{CONFIDENT}"] = ats_above(terms, val, [0.0, CONFIDENT])
    return terms, history


def check_keep_above(keep_above: float) -> None:
    """The fit keeps its epoch by ATS-T(`keep_above`): a softmax threshold, in [0, 1)."""
    if not 0.0 <= keep_above < 1.0:
        raise ValueError(f"keep_above is a score threshold in [0, 1); got {keep_above}")


def _rows(start: Tensor, segments: Tensor) -> Tensor:
    """The rows of some segments (indices into `start`'s), end to end, in their order."""
    first, lengths = start[segments], start[segments + 1] - start[segments]
    # where each row's segment begins
    begins = segment_starts(lengths)[:-1].repeat_interleave(lengths)
    within = torch.arange(len(begins), device=start.device) - begins
    return first.repeat_interleave(lengths) + within


def _copy(state: dict[str, Tensor]) -> dict[str, Tensor]:
    return {k: v.clone() for k, v in state.items()}


def refit(
    ckpt: str | Path,
    train_samples: Iterable[Sample],
    val_samples: Iterable[Sample],
    out: str | Path,
    epochs: int = REFIT_EPOCHS,
    seed: int = 0,
    progress: bool = False,
    ends: bool = False,
    keep_above: float = 0.0,
) -> dict[str, Any]:
    """Record the model of `ckpt` on both sets, fit its two terms (with `ends`, on the parts'
    end sizes too; the epoch of the best validation ATS-T(`keep_above`) kept, as `fit`), save
    the model with them to `out` (with the checkpoint's training record, and how the terms were
    fitted); the summary."""
    check_keep_above(keep_above)  # before the record, not after it
    saved = read_checkpoint(ckpt)
    model = with_both_terms(saved, ends)
    train, val = record(model, train_samples, progress), record(model, val_samples, progress)
    cfg = model.cfg
    own = None
    was = saved["config"]
    if was.pair_size and was.pair_family and was.pair_ends == cfg.pair_ends:  # its own, to beat
        own = Terms(model.pair_size, model.pair_family)
    terms, history = fit(
        cfg, train, val, epochs, seed=seed, start=own, progress=progress, keep_above=keep_above
    )
    summary = {
        "ckpt": str(ckpt),
        "train_samples": len(train),
        "val_samples": len(val),
        "epochs": epochs,
        "seed": seed,
        "ends": cfg.pair_ends,
        "val_ats_without_terms": ats(None, val),
        **history,
    }
    read = " (with the parts' end sizes)" if cfg.pair_ends else ""
    how = (
        f"tcmodel refit: the pairs' size and family terms{read} fitted on the recorded outputs of "
        f"{len(train)} training samples, {epochs} epochs, seed {seed}, the best of "
        f"{len(val)} validation samples' {history['kept_by']} kept (epoch "
        f"{history['best_epoch']}, ATS {history['val_ats']:.3f}, ATS-T({CONFIDENT}) "
        f"{history[f'val_ats_t{CONFIDENT}']:.3f})"
    )
    save_with_terms(out, saved, model, terms, how)
    return summary


def save_with_terms(
    out: str | Path, saved: dict[str, Any], model: TCGRCNN, terms: Terms, how: str
) -> None:
    """`model` (`with_both_terms` of the checkpoint read as `saved`) with the fitted `terms`
    put in, saved to `out` with the checkpoint's training record and `how` they were fitted."""
    assert model.pair_size is not None and model.pair_family is not None
    model.pair_size.load_state_dict(terms.size.state_dict())
    model.pair_family.load_state_dict(terms.family.state_dict())
    saved["model_config"] = model.cfg.to_dict()  # with both terms
    save_with_record(out, saved, model, "pair_terms", how)


def is_target(samples: Sequence[Sample], pairs: Tensor, owner: Tensor) -> Tensor:
    """Whether each pair (parts within its sample, i < j; `owner` its sample) is the target."""
    targets = []
    for s in samples:
        position = {p.index: j for j, p in enumerate(s.parts)}
        targets.append(sorted(position[i] for i in s.target.parts))
    return (pairs == torch.tensor(targets)[owner]).all(1)


def _batches(items: Iterable[Any], size: int) -> Iterator[list[Any]]:
    """`items` in lists of `size`, the last one shorter (itertools.batched from Python 3.12)."""
    chunk: list[Any] = []
    for item in items:
        chunk.append(item)
        if len(chunk) == size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def _bar(items: Iterable[Any], progress: bool, what: str) -> Iterator[Any]:
    if not progress:
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, desc=what, unit="sample" if what == "record" else "epoch")
