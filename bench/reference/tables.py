"""Tables I and II of the reference runs beside the paper's, as markdown for docs/results.md.

    .venv/bin/python bench/reference/tables.py --ref runs/reference [--figures docs/images/results]

Reads `table1.json` and `table1_gt.json` (`recipe.sh eval`), `table2.json` (`recipe.sh sim`),
the seed study's `seeds.json` and `seeds_gt.json` (`recipe.sh eval`) and, if present,
`failures.json` (`analyse.py`); prints the tables. With `--before DIR`, the same files of the
runs at an earlier step (copied there before they were resumed), each run's figures then and
now.
"""

from __future__ import annotations

import argparse
import json
from itertools import combinations
from pathlib import Path

from scipy.stats import binomtest
from tcmodel.config import PAPER_NAMES
from tcmodel.evaluate import number as num
from tcmodel.evaluate import percent as pct
from tcrobot.trials import fills_roles, success_cells

# The paper's Table I: ATS, ATS-T(0.5), ATS-T(0.7), ATS-T(0.9) in %, APE (px), RQE, fps
PAPER_TABLE1 = {
    "tc-rcnn-or": (32.2, 31.0, 16.2, 2.2, 26.32, 0.19, 7.6),
    "tc-grcnn-or": (27.6, 27.4, 19.4, 3.6, 24.26, 0.26, 7.1),
    "tc-rcnn-sr": (56.0, 54.4, 46.4, 20.2, 7.05, 0.05, 7.9),
    "tc-grcnn-sr": (63.8, 63.8, 63.4, 53.6, 5.15, 0.06, 7.2),
}
# The paper's Table II (a physical Baxter, 10 trials per part count): successes of 3, 4, 5, 6
PAPER_TABLE2 = {
    "tc-rcnn-or": (2, 2, 1, 0),
    "tc-grcnn-or": (2, 0, 0, 1),
    "tc-rcnn-sr": (6, 4, 6, 4),
    "tc-grcnn-sr": (8, 6, 7, 6),
}
ORDER = ("tc-rcnn-or", "tc-grcnn-or", "tc-rcnn-sr", "tc-grcnn-sr")  # the paper's row order


def table1(reports: list[dict], gt_reports: list[dict], width: int) -> str:
    """Ours and the paper's, row by row, and two column groups the paper does not have: the
    symmetry-aware rotation error, and the pair choice and geometry on the labels' boxes
    (`--gt-boxes`), which take detection out. APE is also given as a fraction of the image
    width, because the paper's 5.15 px are at 640 px and ours at `width`."""
    by_variant = {r["variant"]: r for r in reports}
    gt_by_variant = {r["variant"]: r for r in gt_reports}
    rows = [
        "| Algorithm | | ATS | ATS-T(0.5) | ATS-T(0.7) | ATS-T(0.9) | APE (px) | APE (% width) "
        "| RQE | rot mean | rot median | rot <= 30 deg | labels' boxes: ATS | ATS-T(0.9) "
        "| APE (px) | rot median | rot <= 30 deg | box AP50 | fps |",
        "|" + "---|" * 19,
    ]
    for v in ORDER:
        p = PAPER_TABLE1[v]
        rows.append(
            f"| {PAPER_NAMES[v]} | paper | {p[0]} | {p[1]} | {p[2]} | {p[3]} | {p[4]} "
            f"| {100 * p[4] / 640:.2f} | {p[5]} |" + " - |" * 9 + f" {p[6]} |"
        )
        r = by_variant.get(v)
        if r is None:
            continue
        t = r["ats_t"]
        ape = r["ape_px"]
        rows.append(
            f"| | **ours** | {pct(r['ats'])} | {pct(t['0.5'])} | {pct(t['0.7'])} "
            f"| {pct(t['0.9'])} | {num(ape)} | {num(None if ape is None else 100 * ape / width)} "
            f"| {num(r['rqe'])} | {num(r['rot_deg'], 1)} | {num(r['rot_deg_median'], 1)} "
            f"| {pct(r['rot_acc_30'])} | {gt_cells(gt_by_variant.get(v))} "
            f"| {pct(r['box_ap50'])} | {num(r['fps'], 1)} |"
        )
    return "\n".join(rows) + "\n"


def gt_cells(r: dict | None) -> str:
    """A report's cells on the labels' boxes: ATS, ATS-T(0.9), APE, rot median, within 30."""
    if r is None:
        return "- | - | - | - | -"
    return (
        f"{pct(r['ats'])} | {pct(r['ats_t']['0.9'])} | {num(r['ape_px'])} "
        f"| {num(r['rot_deg_median'], 1)} | {pct(r['rot_acc_30'])}"
    )


def seed_study(reports: list[dict], gt_reports: list[dict], sims: list[dict]) -> str:
    """TC-GRCNN(SR) trained with several seeds, one row each, then the spread (max - min)."""
    built = {r["source"]: r["total"]["rate"] for r in sims}
    rows = [
        "| run | ATS | ATS-T(0.9) | APE (px) | rot median | labels' boxes: ATS | rot median "
        "| box AP50 | built in sim |",
        "|" + "---|" * 9,
    ]
    columns: list[list[float | None]] = []
    for own, gt in zip(reports, gt_reports, strict=True):
        values = [
            100 * own["ats"], 100 * own["ats_t"]["0.9"], own["ape_px"], own["rot_deg_median"],
            100 * gt["ats"], gt["rot_deg_median"], 100 * own["box_ap50"],
            None if own["ckpt"] not in built else 100 * built[own["ckpt"]],
        ]  # fmt: skip
        columns.append(values)
        cells = " | ".join("-" if x is None else f"{x:.1f}" for x in values)
        rows.append(f"| {Path(own['ckpt']).parent.name} | {cells} |")
    spreads = []
    for column in zip(*columns, strict=True):
        known = [x for x in column if x is not None]
        spreads.append(f"{max(known) - min(known):.1f}" if len(known) > 1 else "-")
    rows.append("| **spread (max - min)** | " + " | ".join(spreads) + " |")
    return "\n".join(rows) + "\n"


def roles_filled(run: dict) -> str:
    """Builds whose two picked parts are a pair the labels give a fitness > 0 (they fill the two
    roles of a construction), of all builds: the simulator passes any tool at IoU >= 0.5, and a
    large right part with a wrong small one can reach that."""
    built = sum(bool(s.get("success")) for s in run["samples"])
    return f"{sum(fills_roles(s) for s in run['samples'])} of {built}"


def table2(runs: list[dict]) -> str:
    rows = [
        "| Algorithm | | 3 | 4 | 5 | 6 | Total | of the builds, a pair that fills the roles |",
        "|" + "---|" * 8,
    ]

    by_source = {Path(r["source"]).parent.name: r for r in runs if r["source"] != "oracle"}
    for v in ORDER:
        p = PAPER_TABLE2[v]
        rows.append(
            f"| {PAPER_NAMES[v]} | paper (Baxter) | "
            + " | ".join(f"{s}/10" for s in p)
            + f" | {100 * sum(p) / 40:.1f}% | |"
        )
        if v in by_source:
            run = by_source[v]
            rows.append(f"| | **ours** (sim) | {success_cells(run)} | {roles_filled(run)} |")
    for r in runs:
        if r["source"] == "oracle":
            rows.append(
                f"| oracle (the labels) | ours (sim) | {success_cells(r)} | {roles_filled(r)} |"
            )
    return "\n".join(rows) + "\n"


def breakdown(reports: list[dict], key: str) -> str:
    """ATS of every variant per part count or per tool family."""
    groups = sorted(
        {g for r in reports for g in r[key]}, key=lambda g: (len(g), g) if key == "by_parts" else g
    )
    by_variant = {r["variant"]: r for r in reports}
    head = "| " + ("parts" if key == "by_parts" else "tool family") + " | samples | "
    rows = [head + " | ".join(PAPER_NAMES[v] for v in ORDER if v in by_variant) + " |"]
    rows.append("|" + "---|" * (2 + len([v for v in ORDER if v in by_variant])))
    for g in groups:
        n = next(r[key][g]["samples"] for r in reports if g in r[key])
        cells = [pct(by_variant[v][key].get(g, {}).get("ats")) for v in ORDER if v in by_variant]
        rows.append(f"| {g} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def outcomes(failures: dict) -> str:
    """Each run's test samples by outcome, and the right pairs by what the simulation made of
    them where it ran."""
    # the kinds as analyse.py wrote them, in its order
    first = next(failures[v] for v in ORDER if v in failures)
    kinds, sims = list(first["outcomes"]), list(first.get("correct_in_sim", {}))
    head = kinds + [f"correct: {k}" if i == 0 else k for i, k in enumerate(sims)]
    rows = ["| Algorithm | " + " | ".join(head) + " |", "|" + "---|" * (1 + len(head))]
    for v in ORDER:
        if v in failures:
            o, built = failures[v]["outcomes"], failures[v].get("correct_in_sim", {})
            cells = [str(o[k]) for k in kinds] + [str(built.get(k, "-")) for k in sims]
            rows.append(f"| {PAPER_NAMES[v]} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def built_by_family(failures: dict) -> str:
    """Each run's simulated builds per tool family (analyse.py counts them from table2.json)."""
    runs = [v for v in ORDER if "built_by_family" in failures.get(v, {})]
    if not runs:
        return ""
    families = sorted({f for v in runs for f in failures[v]["built_by_family"]})
    rows = ["| tool family | samples | " + " | ".join(PAPER_NAMES[v] for v in runs) + " |"]
    rows.append("|" + "---|" * (2 + len(runs)))
    for f in families:
        counts = [failures[v]["built_by_family"].get(f, {}) for v in runs]
        n = max(c.get("samples", 0) for c in counts)
        rows.append(f"| {f} | {n} | " + " | ".join(str(c.get("built", 0)) for c in counts) + " |")
    return "\n".join(rows) + "\n"


def paired(sets: dict[str, set[int]], what: str) -> str:
    """Every two variants on the same test samples (`sets`: each variant's scene indices where
    it got `what` right): where both did, where only one, and the sign test's two-sided p of
    the samples only one got. Paired on the same samples, a difference is read against its own
    noise, not only the seeds' spread."""
    runs = [v for v in ORDER if v in sets]
    if len(runs) < 2:
        return ""
    rows = [f"| variants (a, b) | both {what} | only a | only b | sign test p |", "|" + "---|" * 5]
    for a, b in combinations(runs, 2):
        only_a, only_b = len(sets[a] - sets[b]), len(sets[b] - sets[a])
        p = binomtest(only_a, only_a + only_b).pvalue if only_a + only_b else 1.0
        rows.append(
            f"| {PAPER_NAMES[a]}, {PAPER_NAMES[b]} | {len(sets[a] & sets[b])} | {only_a} "
            f"| {only_b} | {p:.2f} |"
        )
    rows.append(f"\n{len(set().union(*(sets[v] for v in runs)))} samples {what} by at least one.")
    return "\n".join(rows) + "\n"


def by_run(reports: list[dict]) -> dict[str, dict]:
    """Reports keyed by their run's folder name (a run may be in table1 and in seeds)."""
    return {Path(r["ckpt"]).parent.name: r for r in reports}


def longer(before: dict[str, list], now: dict[str, list]) -> str:
    """Each run's figures at the earlier step and now: what the extra steps did. `before` and
    `now` hold the reports on the model's own boxes ("own"), on the labels' ("gt") and the
    simulation's runs ("sim")."""
    columns = ("ATS", "labels' boxes: ATS", "ATS-T(0.9)", "APE (px)", "rot median", "box AP50")
    rows = [
        "| run | " + " | ".join(columns) + " | built in sim |",
        "|" + "---|" * (len(columns) + 2),
    ]

    def figures(sets: dict[str, list], run: str) -> list[float] | None:
        own, gt = by_run(sets["own"]).get(run), by_run(sets["gt"]).get(run)
        if own is None or gt is None:
            return None
        built = {Path(r["source"]).parent.name: r for r in sets["sim"] if r["source"] != "oracle"}
        return [
            100 * own["ats"], 100 * gt["ats"], 100 * own["ats_t"]["0.9"], own["ape_px"],
            own["rot_deg_median"], 100 * own["box_ap50"],
            100 * built[run]["total"]["rate"] if run in built else float("nan"),
        ]  # fmt: skip

    for run in by_run(now["own"]):
        then, later = figures(before, run), figures(now, run)
        if then is None or later is None:
            continue
        cells = " | ".join(f"{a:.1f} -> {b:.1f}" for a, b in zip(then, later, strict=True))
        rows.append(f"| {run} | {cells} |")
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", type=Path, default=Path("runs/reference"))
    ap.add_argument("--figures", type=Path, default=Path("docs/images/results"))
    ap.add_argument("--width", type=int, default=320, help="image width of the test set")
    ap.add_argument("--before", type=Path, help="the same runs' files at an earlier step")
    args = ap.parse_args()

    def read(name: str, folder: Path | None = None):
        path = (folder or args.ref) / name
        return json.loads(path.read_text()) if path.exists() else None

    reports = read("table1.json")
    if reports is None:
        raise SystemExit(f"{args.ref / 'table1.json'}: not there; run recipe.sh eval first")
    print("## Table I\n\n" + table1(reports, read("table1_gt.json") or [], args.width))
    sims = (read("table2.json") or {"runs": []})["runs"]
    if sims:
        print("## Table II\n\n" + table2(sims))
        built = {
            Path(r["source"]).parent.name: {
                row["scene_index"] for row in r["samples"] if row.get("success")
            }
            for r in sims
            if r["source"] != "oracle"
        }
        if table := paired(built, "built"):
            print("## The variants paired on the same samples: built in simulation\n\n" + table)
    seeds, seeds_gt = read("seeds.json"), read("seeds_gt.json")
    if seeds is not None and seeds_gt is not None:
        print("## Seed study\n\n" + seed_study(seeds, seeds_gt, sims))
    if args.before is not None:
        sets = {}
        for key, folder in (("before", args.before), ("now", args.ref)):
            sets[key] = {
                "own": (read("table1.json", folder) or []) + (read("seeds.json", folder) or []),
                "gt": (read("table1_gt.json", folder) or [])
                + (read("seeds_gt.json", folder) or []),
                "sim": (read("table2.json", folder) or {"runs": []})["runs"],
            }
        print(f"## Then ({args.before}) and now\n\n" + longer(sets["before"], sets["now"]))
    print("## ATS by part count\n\n" + breakdown(reports, "by_parts"))
    print("## ATS by tool family\n\n" + breakdown(reports, "by_family"))
    failures = args.figures / "failures.json"
    if failures.exists():
        analysis = json.loads(failures.read_text())
        print("## Outcomes\n\n" + outcomes(analysis))
        right = {v: set(r["correct_scenes"]) for v, r in analysis.items() if "correct_scenes" in r}
        if table := paired(right, "right"):
            print("## The variants paired on the same samples: the right pair\n\n" + table)
        if built := built_by_family(analysis):
            print("## Built in simulation, by tool family\n\n" + built)


if __name__ == "__main__":
    main()
