"""What limits the reference runs: their curves side by side, why each test sample fails, and a
picture of typical failures (docs/results.md).

    .venv/bin/python bench/reference/analyse.py --ref runs/reference --out docs/images/results

Every test sample is sorted into one outcome: `correct` (the top pair is the target pair),
`tool missed` (no tool detection at IoU >= 0.5), `part missed` (one of the target's two parts
has no detection at IoU >= 0.5, so no pair can be right), or `wrong pair` (both target parts
were detected but another pair scored higher). With the simulation's report (`recipe.sh sim`
writes `table2.json`, and its build pictures with `--pictures`), the correct ones are split
again by what the simulation made of them: `built`, `not built` (the plan was executed and the
tool came out wrong: the geometry failed) or `no plan` (perception found no part in a box),
and every run's builds are counted by the reference tool's family.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
from tcgen import Sample
from tcgen.preview import colourise
from tcmodel.config import PAPER_NAMES, VARIANTS
from tcmodel.evaluate import iter_samples
from tcmodel.metrics import Prediction, SampleScore, score_sample
from tcmodel.predict import load

OUTCOMES = ("correct", "tool missed", "part missed", "wrong pair")
SIM_OUTCOMES = ("built", "not built", "no plan")  # of the correct ones, in simulation
GREEN, RED, WHITE = (60, 200, 60), (60, 60, 230), (255, 255, 255)


def outcome(score: SampleScore) -> str:
    """Which of OUTCOMES one scored prediction is."""
    if score.correct:
        return "correct"
    if not score.tool_found:
        return "tool missed"
    if not score.target_found:
        return "part missed"
    return "wrong pair"


def sim_rows(ref: Path) -> dict[tuple[str, int], dict]:
    """The simulation's row of every (run folder, scene index), where `table2.json` exists."""
    path = ref / "table2.json"
    if not path.exists():
        return {}
    runs = json.loads(path.read_text())["runs"]
    return {
        (Path(run["source"]).parent.name, row["scene_index"]): row
        for run in runs
        for row in run["samples"]
    }


def sim_outcome(row: dict) -> str:
    """Which of SIM_OUTCOMES a simulation row is."""
    if row.get("success"):
        return "built"
    return "no plan" if str(row.get("reason", "")).startswith("no plan") else "not built"


def smooth(values: list[float], window: int = 25) -> np.ndarray:
    """A running mean, over at most an eighth of the points so a short log keeps its start."""
    v = np.asarray(values, dtype=np.float64)
    window = min(window, max(1, len(v) // 8))
    return np.convolve(v, np.ones(window) / window, mode="valid")


def plot_curves(ref: Path, variants: list[str], path: Path) -> None:
    """The pair-branch losses and validation ATS of every run, on shared axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = ("fitness", "attach", "quaternion", "val_ats")
    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    for v in variants:
        with open(ref / v / "metrics.csv") as f:
            rows = list(csv.DictReader(f))
        for ax, key in zip(axes, keys, strict=True):
            pts = [(int(r["step"]), float(r[key])) for r in rows if r.get(key)]
            if not pts:
                continue
            steps, vals = zip(*pts, strict=True)
            if key == "val_ats":
                ax.plot(steps, vals, marker="o", label=PAPER_NAMES[v])
            else:
                ys = smooth(list(vals))
                ax.plot(steps[len(steps) - len(ys) :], ys, label=PAPER_NAMES[v])
    for ax, key in zip(axes, keys, strict=True):
        ax.set_title("validation ATS" if key == "val_ats" else f"{key} loss (smoothed)")
        ax.set_xlabel("step")
        if key != "val_ats":
            ax.set_yscale("log")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def panel(sample: Sample, prediction: Prediction, label: str) -> np.ndarray:
    """Tool image | parts image: the target pair in green, the model's top pair in red."""
    tool = colourise(sample.tool_depth, sample.camera, 0.06)
    parts = colourise(sample.parts_depth, sample.camera, 0.06)
    x1, y1, x2, y2 = (round(c) for c in prediction.tool_box)
    cv2.rectangle(tool, (x1, y1), (x2, y2), WHITE, 1)
    position = {p.index: k for k, p in enumerate(sample.parts)}
    for i in sample.target.parts:
        x1, y1, x2, y2 = sample.parts[position[i]].box
        cv2.rectangle(parts, (x1, y1), (x2, y2), GREEN, 2)
    for k in prediction.pairs[int(np.argmax(prediction.scores))]:
        x1, y1, x2, y2 = (round(c) for c in prediction.part_boxes[k])
        cv2.rectangle(parts, (x1, y1), (x2, y2), RED, 1)
    image = np.hstack([tool, np.full((tool.shape[0], 4, 3), 255, np.uint8), parts])
    text = f"{label}: {sample.tool.family}, {len(sample.parts)} parts"
    cv2.putText(image, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, WHITE, 1, cv2.LINE_AA)
    return image


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", type=Path, default=Path("runs/reference"))
    ap.add_argument("--out", type=Path, default=Path("docs/images/results"))
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--picture-of", default="tc-grcnn-sr", help="variant whose failures to draw")
    ap.add_argument("--rows", type=int, default=3, help="failures drawn of each kind")
    ap.add_argument("--limit", type=int, help="only the first N test samples (a quick look)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    plot_curves(args.ref, args.variants, args.out / "curves-all.png")
    for v in args.variants:
        if (args.ref / v / "curves.png").exists():  # written when a run ends
            shutil.copy(args.ref / v / "curves.png", args.out / f"{v}-curves.png")

    samples = list(iter_samples(args.ref / "data" / "test", args.limit))
    sims = sim_rows(args.ref)
    summary: dict[str, dict] = {}
    drawn: dict[str, list[np.ndarray]] = {"part missed": [], "wrong pair": []}
    not_built: list[Path] = []  # build pictures of right pairs the geometry failed
    for v in args.variants:
        model = load(args.ref / v / "last.pt")
        counts: Counter = Counter()
        in_sim: Counter = Counter()
        by_parts: dict[str, Counter] = {}
        built_by_family: dict[str, Counter] = {}  # samples and builds of each tool family
        correct_scenes: list[int] = []  # for tables.py's paired comparison of the variants
        for sample in samples:
            prediction = model.predict_sample(sample).prediction
            kind = outcome(score_sample(prediction, sample))
            counts[kind] += 1
            if kind == "correct":
                correct_scenes.append(sample.scene_index)
            by_parts.setdefault(str(len(sample.parts)), Counter())[kind] += 1
            sim = sims.get((v, sample.scene_index))
            if sim is not None:
                family = built_by_family.setdefault(sample.tool.family, Counter())
                family["samples"] += 1
                family["built"] += bool(sim.get("success"))
            if kind == "correct" and sim is not None:
                built = sim_outcome(sim)
                in_sim[built] += 1
                if built == "not built" and v == args.picture_of and "picture" in sim:
                    not_built.append(Path(sim["picture"]))
            if v == args.picture_of and kind in drawn and len(drawn[kind]) < args.rows:
                drawn[kind].append(panel(sample, prediction, kind))
        summary[v] = {
            "outcomes": {k: counts[k] for k in OUTCOMES},
            "by_parts": {n: {k: c[k] for k in OUTCOMES} for n, c in sorted(by_parts.items())},
            "correct_scenes": correct_scenes,
        }
        if sims:
            summary[v]["correct_in_sim"] = {k: in_sim[k] for k in SIM_OUTCOMES}
            summary[v]["built_by_family"] = {f: dict(c) for f, c in sorted(built_by_family.items())}
        print(PAPER_NAMES[v], summary[v]["outcomes"], summary[v].get("correct_in_sim", ""))
    (args.out / "failures.json").write_text(json.dumps(summary, indent=2) + "\n")
    rows = drawn["wrong pair"] + drawn["part missed"]
    if rows:
        picture = args.out / "failures.jpg"  # a photo-like picture: JPEG keeps it small
        cv2.imwrite(str(picture), np.vstack(rows), [cv2.IMWRITE_JPEG_QUALITY, 85])
    builds = [cv2.imread(str(p)) for p in not_built if p.is_file()][: 2 * args.rows]
    if builds:
        if len(builds) % 2:  # two to a row
            builds.append(np.zeros_like(builds[0]))
        grid = np.vstack([np.hstack(builds[k : k + 2]) for k in range(0, len(builds), 2)])
        cv2.imwrite(str(args.out / "not-built.png"), grid)


if __name__ == "__main__":
    main()
