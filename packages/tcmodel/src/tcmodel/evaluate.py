"""`tcmodel eval`: the metrics of DESIGN.md on held-out samples, batch 1, with the detector's boxes
(or, `gt_boxes`, the labelled ones).

fps counts whole predictions (both depth maps prepared, the forward, the mapping back to pixels)
after a few warm-up samples, as a robot calling the model would see it.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from tcgen import Sample

from .config import PAPER_NAMES
from .metrics import breakdown, score_sample, summarise
from .predict import Predictor, load

WARMUP = 3


def iter_samples(
    shards: str | Path | Sequence[str | Path],
    limit: int | None = None,
    allow_incomplete: bool = False,
) -> Iterator[Sample]:
    """Samples of the shards in order (shard by shard, scene order), at most `limit`; an
    incomplete job only if `allow_incomplete`."""
    from .data import open_reader, resolve

    n = 0
    for path in resolve(shards, allow_incomplete):
        for sample in open_reader(path):  # type: ignore[attr-defined]
            if limit is not None and n >= limit:
                return
            yield sample
            n += 1


def evaluate(
    predictor: Predictor,
    samples: Iterable[Sample],
    limit: int | None = None,
    gt_boxes: bool = False,
) -> dict[str, Any]:
    """The report of one model on `samples` (see DESIGN.md, "Reports"), with ATS, APE and
    rotation error by part count and by tool family. `gt_boxes` runs the pair branch on the
    labelled boxes instead of the detector's: fitness and geometry judged apart from detection
    (box AP is then 1 by construction)."""
    scores, times, parts, families = [], [], [], []
    for k, sample in enumerate(samples):
        if limit is not None and k >= limit:
            break
        t0 = time.perf_counter()
        result = predictor.predict_sample(sample, gt_boxes)
        times.append(time.perf_counter() - t0)
        scores.append(score_sample(result.prediction, sample))
        parts.append(str(len(sample.parts)))
        families.append(sample.tool.family)
    timed = times[WARMUP:] if len(times) > WARMUP else times
    cfg = predictor.cfg
    return {
        "variant": cfg.variant,
        **summarise(scores),
        "fps": len(timed) / sum(timed) if timed and sum(timed) > 0 else None,
        "preset": cfg.preset,
        "gt_boxes": gt_boxes,
        "by_parts": breakdown(scores, parts),
        "by_family": breakdown(scores, families),
    }


def evaluate_checkpoint(
    ckpt: str | Path,
    shards: str | Path | Sequence[str | Path],
    limit: int | None = None,
    device: str = "cpu",
    allow_incomplete: bool = False,
    gt_boxes: bool = False,
) -> dict[str, Any]:
    predictor = load(ckpt, device=device)
    report = evaluate(predictor, iter_samples(shards, limit, allow_incomplete), gt_boxes=gt_boxes)
    report["ckpt"] = str(ckpt)
    return report


def percent(x: float | None) -> str:
    """A fraction as a percentage with one decimal, '-' for none: the tables' cells."""
    return "-" if x is None else f"{100 * x:.1f}"


def number(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown_table(reports: Sequence[dict[str, Any]]) -> str:
    """Reports as the paper's Table I (ATS values in percent), plus our fairer columns."""
    head = (
        "| Algorithm | ATS | ATS-T(0.5) | ATS-T(0.7) | ATS-T(0.9) | APE | RQE | Speed(fps) "
        "| APE (eucl. px) | rot (deg) | box AP50 | samples |"
    )
    rows = [head, "|" + "---|" * 12]
    for r in reports:
        t = r["ats_t"]
        name = PAPER_NAMES.get(r["variant"], r["variant"])
        name += " (GT boxes)" if r.get("gt_boxes") else ""
        rows.append(
            f"| {name} | {percent(r['ats'])} "
            f"| {percent(t['0.5'])} | {percent(t['0.7'])} | {percent(t['0.9'])} "
            f"| {number(r['ape_px'])} | {number(r['rqe'])} "
            f"| {number(r['fps'], 1)} | {number(r['ape_euclid_px'])} | {number(r['rot_deg'], 1)} "
            f"| {percent(r['box_ap50'])} | {r['samples']} |"
        )
    return "\n".join(rows) + "\n"
