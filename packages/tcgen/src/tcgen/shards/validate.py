"""Whole-dataset validation: what `tcgen inspect` runs and prints, as data, so the HTTP service
and CI can call it too. Every problem names its file."""

from __future__ import annotations

import statistics
from collections import Counter
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

from ..sample import SCHEMA_VERSION
from .checks import check_sample
from .errors import DatasetError, ShardError
from .manifest import MANIFEST_NAME, Manifest, ShardEntry
from .reader import ShardReader, resolve_shards, verify


@dataclass
class Report:
    """Counts and problems over a set of shards."""

    shards: int = 0
    samples: int = 0
    bytes: int = 0
    parts: Counter[int] = field(default_factory=Counter)
    families: Counter[str] = field(default_factory=Counter)
    target_sources: Counter[str] = field(default_factory=Counter)
    seeds: set[int] = field(default_factory=set)
    generators: set[str] = field(default_factory=set)
    schema_versions: set[int] = field(default_factory=set)
    part_sides: list[int] = field(default_factory=list)  # long side of every part's box, px
    tool_sides: list[int] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # "path: what is wrong"
    warnings: list[str] = field(default_factory=list)
    manifest: Manifest | None = None

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def median_part_px(self) -> float | None:
        """Median long side of the parts' boxes: how large the parts are framed."""
        return statistics.median(self.part_sides) if self.part_sides else None

    @property
    def median_tool_px(self) -> float | None:
        return statistics.median(self.tool_sides) if self.tool_sides else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "shards": self.shards,
            "samples": self.samples,
            "bytes": self.bytes,
            "bytes_per_sample": self.bytes / self.samples if self.samples else None,
            "parts": {str(k): v for k, v in sorted(self.parts.items())},
            "families": dict(self.families.most_common()),
            "target_sources": dict(self.target_sources.most_common()),
            "seeds": sorted(self.seeds),
            "generators": sorted(self.generators),
            "schema_versions": sorted(self.schema_versions),
            "median_part_px": self.median_part_px,
            "median_tool_px": self.median_tool_px,
            "complete": self.manifest.complete if self.manifest else None,
            "problems": self.problems,
            "warnings": self.warnings,
        }


def _check_shard(
    path: Path,
    report: Report,
    entry: ShardEntry | None,
    manifest: Manifest | None,
    quick: bool,
    seen: dict[tuple[int, int], Path],
) -> None:
    if entry is not None:
        verify(path, entry)
    with ShardReader(path) as r:
        meta = r.metadata
        if manifest is not None:
            if meta["seed"] != manifest.seed or meta["config"] != manifest.config:
                raise ShardError(path, "seed or config differs from the manifest's")
            if entry is not None and (
                len(r) != entry.count
                or [r.scene_indices[0], r.scene_indices[-1]] != list(entry.scenes)
            ):
                raise ShardError(
                    path,
                    f"holds scenes {r.scene_indices[0]}..{r.scene_indices[-1]} "
                    f"({len(r)}), the manifest says {entry.scenes} ({entry.count})",
                )
        for k in r.scene_indices:
            key = (meta["seed"], k)
            if key in seen:
                report.problems.append(f"{path}: scene {k} (seed {key[0]}) is also in {seen[key]}")
            seen[key] = path
        report.shards += 1
        report.bytes += r.size
        report.seeds.add(meta["seed"])
        report.generators.add(str(meta.get("generator")))
        if meta["schema_version"] < SCHEMA_VERSION and meta["schema_version"] not in (
            report.schema_versions
        ):
            report.warnings.append(
                f"{path}: schema {meta['schema_version']} shard: every symmetry is unknown and "
                "the camera was framed as tcgen 0.1 framed it; regenerate it for schema "
                f"{SCHEMA_VERSION}"
            )
        report.schema_versions.add(meta["schema_version"])
        if quick:
            report.samples += len(r)
            return
        n = 0
        for s in r:
            n += 1
            for problem in check_sample(s, meta):
                report.problems.append(f"{path}: scene {s.scene_index}: {problem}")
            report.parts[len(s.parts)] += 1
            report.families[s.tool.family] += 1
            report.tool_sides.append(_long_side(s.tool.box))
            report.part_sides += [_long_side(q.box) for q in s.parts]
            target = s.target
            report.target_sources["+".join(sorted(s.parts[i].source for i in target.parts))] += 1
        report.samples += n


def _long_side(box: list[int]) -> int:
    return max(box[2] - box[0], box[3] - box[1])


def inspect(spec: str | Path, quick: bool = False) -> Report:
    """Validate a shard, a job directory or a glob: structure, CRCs, sha256 against the
    manifest, scene coverage and label invariants. `quick` skips decoding the samples."""
    report = Report()
    path = Path(spec)
    entries: dict[Path, ShardEntry] = {}
    if path.is_dir() and (path / MANIFEST_NAME).exists():
        try:
            report.manifest = Manifest.load(path)
        except DatasetError as e:
            report.problems.append(str(e))
            return report
        m = report.manifest
        assert m is not None
        entries = {path / e.name: e for e in m.shards}
        listed = set(entries)
        for extra in sorted(p for p in path.glob("*.mcap") if p not in listed):
            report.warnings.append(f"{extra}: not in the manifest (ignored)")
        shards = sorted(entries, key=lambda p: entries[p].scenes)
        covered = sorted(k for e in m.shards for k in range(e.scenes[0], e.scenes[1] + 1))
        if len(covered) != len(set(covered)) or any(k >= m.n for k in covered):
            report.problems.append(
                f"{path / MANIFEST_NAME}: shard scene ranges overlap or exceed n"
            )
        if not m.complete:
            report.warnings.append(
                f"{path}: incomplete job, {m.done} of {m.n} samples; run the same `tcgen shard` "
                "again to finish it"
            )
    else:
        if path.is_dir():
            report.problems.append(
                f"{path}: no {MANIFEST_NAME}, so nothing says which shards the job has or "
                "whether it finished"
            )
        try:
            shards = resolve_shards(spec)
        except (FileNotFoundError, DatasetError) as e:
            report.problems.append(str(e))
            return report
    seen: dict[tuple[int, int], Path] = {}
    for p in shards:
        try:
            _check_shard(p, report, entries.get(p), report.manifest, quick, seen)
        except DatasetError as e:
            report.problems.append(str(e))
        except FileNotFoundError as e:
            report.problems.append(f"{p}: missing ({e})")
    if report.manifest is None:
        gaps = report.problems if path.is_dir() else report.warnings
        gaps += [f"{path}: {gap}" for gap in _gaps(seen)]
    return report


def _gaps(seen: dict[tuple[int, int], Path]) -> list[str]:
    """'scenes a..b (seed s) are in no shard' for each hole between the scenes found: a shard
    missing from the middle of a job that has no manifest to say so."""
    by_seed: dict[int, list[int]] = {}
    for seed, k in seen:
        by_seed.setdefault(seed, []).append(k)
    out = []
    for seed, ks in sorted(by_seed.items()):
        ks.sort()
        for a, b in pairwise(ks):
            if b > a + 1:
                out.append(f"scenes {a + 1}..{b - 1} (seed {seed}) are in no shard")
    return out
