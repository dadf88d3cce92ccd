"""`tcgen inspect PATH`: validate shards or a job directory and print what they hold.

Exit status: 0 when everything is sound (and a job directory is complete), 1 when a shard is
broken, a label invariant fails or the job is unfinished; each broken shard is named.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "inspect",
        help="validate shards or a job directory and print a summary",
        description="Check every shard (structure, CRCs, sha256 against the manifest, scene "
        "coverage, label invariants) and summarise the samples.",
    )
    p.add_argument("path", type=Path, help="a shard, a job directory, or a glob (quoted)")
    p.add_argument("--quick", action="store_true", help="skip decoding samples (structure only)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def _counts(c: Counter[Any], limit: int = 12) -> str:
    items = c.most_common(limit)
    more = len(c) - len(items)
    return ", ".join(f"{k} {v}" for k, v in items) + (f", +{more} more" if more > 0 else "")


def run(args: argparse.Namespace) -> int:
    from ..shards.validate import inspect

    report = inspect(str(args.path), quick=args.quick)
    incomplete = report.manifest is not None and not report.manifest.complete
    if args.json:
        print(json.dumps(report.to_dict(), indent=1))
    else:
        m = report.manifest
        head = f"{args.path}: {report.samples} samples in {report.shards} shards"
        if m is not None:
            head += f" (job: {m.done}/{m.n}, {'complete' if m.complete else 'INCOMPLETE'})"
        print(head)
        if report.samples:
            per = report.bytes / report.samples / 1000
            print(f"  {report.bytes / 1e6:.2f} MB, {per:.1f} KB/sample")
        if m is not None:
            print(
                f"  seed {m.seed}, generator {m.generator}, schema {m.schema_version}, "
                f"config {json.dumps(m.config)}"
            )
        elif report.seeds:
            print(f"  seeds {sorted(report.seeds)}, generators {sorted(report.generators)}")
        if report.parts:
            print(
                "  parts per sample: "
                + ", ".join(f"{k}: {v}" for k, v in sorted(report.parts.items()))
            )
            print(f"  tool families: {_counts(report.families)}")
            print(f"  target pair sources: {_counts(report.target_sources)}")
            print(
                f"  median box long side: parts {report.median_part_px:.0f} px, "
                f"tool {report.median_tool_px:.0f} px"
            )
        for w in report.warnings:
            print(f"warning: {w}", file=sys.stderr)
        for prob in report.problems[:50]:
            print(f"BROKEN {prob}", file=sys.stderr)
        if len(report.problems) > 50:
            print(f"... and {len(report.problems) - 50} more problems", file=sys.stderr)
        print("OK" if report.ok and not incomplete else "FAILED")
    return 0 if report.ok and not incomplete else 1
