"""`tcrobot sim`'s engine: plans executed over many shard samples in parallel, and the report.

Each worker process rebuilds a sample's scenes with tcgen from the shard's config, seed and
scene index, checks that the rebuild's labels are the shard's (else the shard came from
another generator and the geometry would not be the one seen), then plans and executes once
per source (the oracle, or a checkpoint). tcgen keeps an OpenGL context and a pybullet client
per process, and torch does not survive a fork well, so workers are spawned, not forked.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from tcgen import GeneratorConfig, Sample
from tcgen.generate import Scene, generate_scene
from tcgen.shards import DatasetError, ShardReader, resolve_shards

from .draw_build import write_build_picture
from .grasp import Gripper
from .perception import PerceptionError
from .plan import SNAP_TOLERANCE, Plan, make_plan
from .prediction import Predict, PredictionError, load_model, oracle
from .sim import SUCCESS_IOU, Outcome, built_and_reference, execute

ORACLE = "oracle"
PART_COUNTS = ("3", "4", "5", "6")


class RebuildError(Exception):
    """tcgen's rebuild of a shard's scene is not the scene the shard's sample was made from."""


def rebuilt_scene(reader: ShardReader, sample: Sample) -> Scene:
    """A shard sample's scene made again by tcgen from the shard's config, seed and scene index
    (the simulator needs the bodies, which a shard does not hold); a rebuild whose labels are
    not the sample's (the shard came from another generator version) raises RebuildError."""
    config = GeneratorConfig.from_dict(reader.metadata["config"])
    scene = generate_scene(config, sample.job_seed, sample.scene_index)
    if scene.sample.labels() != sample.labels():
        raise RebuildError(
            "tcgen's rebuild differs from the shard's sample (another generator version?)"
        )
    return scene


class _Worker:
    """Per-process state: open shards, their configs, loaded models."""

    def __init__(
        self,
        sources: Sequence[str],
        gripper: Gripper,
        snap_tolerance: float,
        strict: bool,
        device: str,
        pictures: Path | None = None,
    ) -> None:
        self.sources = list(sources)
        self.pictures = pictures
        self.gripper = gripper
        self.snap_tolerance = snap_tolerance
        self.strict = strict
        self.readers: dict[str, ShardReader] = {}
        # before any scene is rendered: importing torch's triton into a process that holds
        # a Mesa (llvmpipe) EGL context crashes it, the two LLVMs clash
        self.models: dict[str, Predict] = {s: load_model(s, device) for s in sources if s != ORACLE}

    def reader(self, shard: str) -> ShardReader:
        if shard not in self.readers:
            self.readers[shard] = ShardReader(shard)
        return self.readers[shard]

    def predictor(self, source: str) -> Callable[[Sample], Any]:
        if source == ORACLE:
            return oracle
        model = self.models[source]
        return lambda s: model(s.tool_depth, s.parts_depth, s.camera)

    def run(self, shard: str, scene_index: int) -> list[dict[str, Any]]:
        reader = self.reader(shard)
        sample = reader[scene_index]
        base = {
            "shard": shard,
            "scene_index": scene_index,
            "parts": len(sample.parts),
            "target": sample.target.parts,
            "target_fitness": sample.target.fitness,
        }
        try:
            scene = rebuilt_scene(reader, sample)
        except RebuildError as e:
            return [{**base, "source": s, "error": str(e)} for s in self.sources]
        return [self._trial(base, scene, source) for source in self.sources]

    def _trial(self, base: dict[str, Any], scene, source: str) -> dict[str, Any]:
        sample = scene.sample
        row: dict[str, Any] = {**base, "source": source}
        start = time.perf_counter()
        try:
            prediction = self.predictor(source)(sample)
            predicted = time.perf_counter()
            plan = make_plan(
                prediction,
                sample.parts_depth,
                sample.camera,
                gripper=self.gripper,
                snap_tolerance=self.snap_tolerance,
            )
        except (PerceptionError, PredictionError) as e:
            return {**row, "success": False, "iou": 0.0, "reason": f"no plan: {e}"}
        planned = time.perf_counter()
        outcome = execute(scene, plan, self.gripper, self.strict)
        row.update(
            pair=list(plan.pair),
            built=outcome.built,
            success=outcome.success,
            iou=round(outcome.iou, 6),
            fitness=outcome.fitness,
            reason=outcome.reason,
            problems=outcome.problems,
            predict_ms=round(1000 * (predicted - start), 2),
            plan_ms=round(1000 * (planned - predicted), 2),
            sim_ms=round(1000 * (time.perf_counter() - planned), 2),
        )
        if self.pictures is not None and outcome.placed_poses:
            try:
                row["picture"] = str(self._draw(base, scene, source, plan, outcome))
            except OSError as e:  # the trial stands; only its picture is missing
                row["picture_error"] = str(e)
        return row

    def _draw(
        self, base: dict[str, Any], scene: Scene, source: str, plan: Plan, outcome: Outcome
    ) -> Path:
        """The built tool beside its reference, named by source, job folder, shard and scene."""
        assert self.pictures is not None
        shard = Path(base["shard"])
        label = source_label(source).replace("/", "-")
        path = self.pictures / f"{label}-{shard.parent.name}-{shard.stem}-{base['scene_index']}.png"
        pair = (outcome.built[0], outcome.built[1])
        parts, reference = built_and_reference(scene, pair, outcome.placed_poses, plan.build_point)
        write_build_picture(path, parts, reference, outcome.iou, outcome.reason)
        return path


_SETTINGS: tuple | None = None
_STATE: _Worker | None = None


def _init(*settings: Any) -> None:
    """Pool initializer: only keep the settings. A failure here would not reach the parent
    (the pool respawns the worker forever), so the worker is built in its first task."""
    global _SETTINGS, _STATE
    # one thread each: the workers already fill the cores
    for var in ("LP_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    _SETTINGS, _STATE = settings, None


def _run(task: tuple[str, int]) -> list[dict[str, Any]]:
    global _STATE
    if _STATE is None:
        assert _SETTINGS is not None
        _STATE = _Worker(*_SETTINGS)
    try:
        return _STATE.run(*task)
    except (DatasetError, KeyError) as e:  # a corrupt or missing sample: the rest go on
        return _error_rows(task, _STATE.sources, str(e).strip("'\""))


def _error_rows(task: tuple[str, int], sources: Sequence[str], error: str) -> list[dict[str, Any]]:
    """The rows of a sample that could not be tried, one per source, as the report lists them."""
    shard, k = task
    return [{"shard": shard, "scene_index": k, "source": s, "error": error} for s in sources]


def tasks_of(
    shards: str | Sequence[str],
    limit: int | None = None,
    allow_incomplete: bool = False,
    note: Callable[[str], None] | None = None,
) -> list[tuple[str, int]]:
    """(shard path, scene index) of every sample, in shard and scene order; an incomplete job
    is refused (IncompleteJobError) unless `allow_incomplete`, and then `note` is told."""
    out = []
    for path in resolve_shards(shards, allow_incomplete=allow_incomplete, note=note):
        with ShardReader(path) as r:
            out += [(str(path), k) for k in r.scene_indices]
    return out[:limit] if limit is not None else out


def run_trials(
    tasks: Sequence[tuple[str, int]],
    sources: Sequence[str],
    workers: int = 1,
    gripper: Gripper | None = None,
    snap_tolerance: float = SNAP_TOLERANCE,
    strict: bool = False,
    progress: bool = False,
    device: str = "cpu",
    pictures: Path | None = None,
) -> list[dict[str, Any]]:
    """One result row per (sample, source); `workers` > 1 runs spawned processes. With
    `pictures`, every plan whose picks reached pybullet has its built tool drawn beside its
    reference in that folder (its row's "picture").

    A sample that cannot be read (a corrupt chunk) or whose trial raises is an error row, and
    the others go on, so no failure loses the work done; a worker process that dies ends the
    pool (concurrent.futures says so, where multiprocessing.Pool would wait forever) and the
    samples not tried are error rows."""
    gripper = gripper or Gripper()
    settings = (list(sources), gripper, snap_tolerance, strict, device, pictures)

    def report(done: int) -> None:
        if progress and (done == len(tasks) or done % max(1, len(tasks) // 10) == 0):
            print(f"tcrobot sim: {done}/{len(tasks)} samples", file=sys.stderr, flush=True)

    if workers <= 1:
        _init(*settings)
        rows: list[dict[str, Any]] = []
        for k, task in enumerate(tasks, 1):
            try:
                rows += _run(task)
            except Exception as e:
                rows += _error_rows(task, sources, f"{type(e).__name__}: {e}")
            report(k)
        return rows
    ctx = mp.get_context("spawn")
    results: list[list[dict[str, Any]] | None] = [None] * len(tasks)
    with ProcessPoolExecutor(workers, ctx, initializer=_init, initargs=settings) as pool:
        futures = {pool.submit(_run, task): i for i, task in enumerate(tasks)}
        for done, future in enumerate(as_completed(futures), 1):
            i = futures[future]
            try:
                results[i] = future.result()
            except BrokenProcessPool:
                results[i] = _error_rows(tasks[i], sources, "a worker process died on it")
            except Exception as e:
                results[i] = _error_rows(tasks[i], sources, f"{type(e).__name__}: {e}")
            report(done)
    return [row for result in results for row in result or []]


def _rate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    trials = len(rows)
    successes = sum(bool(r.get("success")) for r in rows)
    return {"trials": trials, "successes": successes, "rate": successes / trials if trials else 0.0}


def summarise(rows: list[dict[str, Any]], source: str) -> dict[str, Any]:
    """DESIGN.md's report for one source: success by part count and in total, plus detail."""
    mine = [r for r in rows if r["source"] == source and "error" not in r]
    errors = [r for r in rows if r["source"] == source and "error" in r]
    by_parts = {n: _rate([r for r in mine if str(r["parts"]) == n]) for n in PART_COUNTS}
    timed = [r for r in mine if "plan_ms" in r]

    def mean(key: str) -> float | None:
        return round(sum(r[key] for r in timed) / len(timed), 2) if timed else None

    return {
        "source": source,
        "by_parts": by_parts,
        "total": _rate(mine),
        # a perfect build of the target scores its labelled fitness: below 0.5 none can pass
        "buildable_targets": sum(r["target_fitness"] >= SUCCESS_IOU for r in mine),
        "grasp_or_placement_problems": sum(bool(r.get("problems")) for r in mine),
        "mean_ms": {"predict": mean("predict_ms"), "plan": mean("plan_ms"), "sim": mean("sim_ms")},
        "errors": [
            {"shard": r["shard"], "scene_index": r["scene_index"], "error": r["error"]}
            for r in errors
        ],
        "samples": mine,
    }


def report(rows: list[dict[str, Any]], sources: Sequence[str]) -> dict[str, Any]:
    """One source: its summary is the report; several: {"runs": [summary, ...]}."""
    summaries = [summarise(rows, s) for s in sources]
    return summaries[0] if len(summaries) == 1 else {"runs": summaries}


def markdown_table(summaries: Sequence[dict[str, Any]]) -> str:
    """Success by part count and in total, one row per source, as the paper's Table II."""
    lines = [
        "| Algorithm | 3 | 4 | 5 | 6 | Total |",
        "|---|---|---|---|---|---|",
    ]
    for s in summaries:
        lines.append(f"| {source_label(s['source'])} | {success_cells(s)} |")
    return "\n".join(lines) + "\n"


def fills_roles(row: dict[str, Any]) -> bool:
    """A build of a pair the labels give a fitness > 0: a construction, not a large right part
    carrying a wrong small one past the IoU threshold."""
    return bool(row.get("success")) and row.get("fitness", 0.0) > 0


def built_line(summary: dict[str, Any]) -> str:
    """One source's count in words, how many of those builds fill the tool's two roles, and
    the picture of its best build (of those that fill the roles first) where one was drawn."""
    total = summary["total"]
    roles = sum(fills_roles(r) for r in summary["samples"])
    line = (
        f"{source_label(summary['source'])}: built {total['successes']} of {total['trials']}"
        f" samples ({100 * total['rate']:.1f}%; {roles} with a pair that fills the two roles)"
    )
    drawn = [r for r in summary["samples"] if "picture" in r]
    if drawn:
        best = max(drawn, key=lambda r: (fills_roles(r), r["iou"]))
        line += f"; its best build (IoU {best['iou']:.2f}) beside its reference: {best['picture']}"
    return line


def success_cells(summary: dict[str, Any]) -> str:
    """One source's Table II cells: successes/trials for 3, 4, 5 and 6 parts, then the rate."""
    by_parts = summary["by_parts"]
    cells = [f"{by_parts[n]['successes']}/{by_parts[n]['trials']}" for n in PART_COUNTS]
    return " | ".join(cells) + f" | {100 * summary['total']['rate']:.1f}%"


def source_label(source: str) -> str:
    """A checkpoint's row name, its run folder and file: runs/tc-grcnn-sr/best.pt is
    tc-grcnn-sr/best."""
    if source == ORACLE:
        return ORACLE
    p = Path(source)
    return f"{p.parent.name}/{p.stem}" if p.parent.name else p.stem
