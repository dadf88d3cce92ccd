"""`tcrobot` command line: `plan` one sample (or raw depth files), `sim` many.

Exit status: 0 done; 1 a plan was written but cannot be executed (its `problems` say why);
2 bad arguments or inputs, with a message naming what is wrong (for `sim`, also when some
samples could not be tried: the report of the others is written first).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

from .grasp import Gripper
from .snapping import TOLERANCE as SNAP_TOLERANCE


def _sources(p: argparse.ArgumentParser, several: bool) -> None:
    g = p.add_argument_group("prediction source")
    if several:
        g.add_argument(
            "--ckpt",
            action="append",
            default=[],
            metavar="FILE",
            help="tcmodel checkpoint; repeat to compare several (a Table II row each)",
        )
    else:
        g.add_argument(
            "--ckpt",
            metavar="FILE",
            help="tcmodel checkpoint (default: the one this repository ships, "
            "datasets/checkpoints/, or $TCMODEL_CHECKPOINT)",
        )
    g.add_argument(
        "--oracle", action="store_true", help="the sample's own labels instead of a model"
    )
    p.add_argument(
        "--gripper-opening",
        type=float,
        default=Gripper.opening,
        metavar="M",
        help=f"widest the gripper opens, metres (default {Gripper.opening})",
    )
    p.add_argument(
        "--snap-tolerance",
        type=float,
        default=float(np.degrees(SNAP_TOLERANCE)),
        metavar="DEG",
        help="rotated rectangles this close to parallel or perpendicular snap to it "
        f"(default {np.degrees(SNAP_TOLERANCE):.0f}; 0 turns snapping off)",
    )
    p.add_argument("--device", default="cpu", help="torch device for --ckpt (default cpu)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tcrobot", description="Tool-construction plans and their simulated execution."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "plan",
        help="a construction plan (JSON, world frame) for one sample or raw depth files",
        description="Plan from shard sample (--shard, --index), or from raw files "
        "(--tool-depth, --parts-depth, --camera) as a robot has them; without --ckpt or --oracle "
        "it uses the checkpoint this repository ships.",
    )
    _sources(p, several=False)
    p.add_argument("--shard", help="an MCAP shard, job directory or glob")
    p.add_argument("--index", type=int, help="scene index in --shard")
    p.add_argument("--tool-depth", type=Path, help="16-bit PNG (mm) or .npy (m)")
    p.add_argument("--parts-depth", type=Path, help="16-bit PNG (mm) or .npy (m)")
    p.add_argument("--camera", type=Path, help="camera JSON: {width, height, K, pose_world}")
    p.add_argument("--out", type=Path, required=True, help="plan JSON to write")
    p.add_argument("--picture", type=Path, help="also draw the plan as a PNG")
    p.set_defaults(func=run_plan)

    s = sub.add_parser(
        "sim",
        help="execute plans in simulation over shards; success by part count",
        description="Rebuild each sample's scenes with tcgen, plan, execute in pybullet "
        "and score; writes DESIGN.md's report and a Table II-like markdown table beside it.",
    )
    _sources(s, several=True)
    s.add_argument("--shards", required=True, help="shard, job directory, glob, or a list (comma)")
    s.add_argument("--out", type=Path, required=True, help="report JSON to write")
    s.add_argument("--workers", default="auto", help="processes (default: one per core)")
    s.add_argument("--limit", type=int, help="only the first N samples")
    s.add_argument(
        "--allow-incomplete",
        action="store_true",
        help="read a job whose manifest is not complete (an interrupted run), saying so",
    )
    s.add_argument(
        "--strict",
        action="store_true",
        help="grasp and placement collisions fail a trial (default: only the shape counts)",
    )
    s.add_argument(
        "--pictures",
        type=Path,
        metavar="DIR",
        help="draw the built tool beside its reference for every plan whose picks reached "
        "pybullet, a PNG each",
    )
    s.set_defaults(func=run_sim)
    return parser


def dumps(obj: object) -> str:
    """Indented JSON with each vector (a list of numbers) on one line: plans are mostly poses."""
    text = json.dumps(obj, indent=2)
    return re.sub(
        r"\[\s+([-+0-9.eE,\s]+?)\s+\]",
        lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]",
        text,
    )


def _fail(command: str, message: object) -> int:
    print(f"tcrobot {command}: {message}", file=sys.stderr)
    return 2


def run_plan(args: argparse.Namespace) -> int:
    from .draw import write_picture
    from .inputs import InputError, check_depth, load_camera, load_depth
    from .perception import PerceptionError
    from .plan import make_plan
    from .prediction import PredictionError, load_model, oracle

    if args.ckpt and args.oracle:
        return _fail("plan", "give one of --ckpt FILE or --oracle, not both")
    raw = [args.tool_depth, args.parts_depth, args.camera]
    from_shard = args.shard is not None or args.index is not None
    if from_shard == any(x is not None for x in raw):
        return _fail(
            "plan", "give either --shard and --index, or --tool-depth, --parts-depth and --camera"
        )
    sample = None
    try:
        if from_shard:
            if args.shard is None or args.index is None:
                return _fail("plan", "--shard and --index go together")
            from tcgen.shards import ShardError, read_sample

            try:
                sample = read_sample(args.shard, args.index)
            except (ShardError, FileNotFoundError, KeyError, ValueError) as e:
                return _fail("plan", e)
            camera = sample.camera
            tool_depth = check_depth(sample.tool_depth_m, camera, "tool depth")
            parts_depth = check_depth(sample.parts_depth_m, camera, "parts depth")
        else:
            if any(x is None for x in raw):
                return _fail(
                    "plan", "raw input needs all of --tool-depth, --parts-depth and --camera"
                )
            if args.oracle:
                return _fail("plan", "--oracle needs a sample's labels: use --shard and --index")
            camera = load_camera(args.camera)
            tool_depth = load_depth(args.tool_depth, camera)
            parts_depth = load_depth(args.parts_depth, camera)
        if args.ckpt and not Path(args.ckpt).is_file():
            return _fail("plan", f"{args.ckpt}: no such checkpoint")
        if not args.oracle and not args.ckpt:
            from tcmodel import default_checkpoint
            from tcmodel.checkpoint import CheckpointError

            try:
                args.ckpt = str(default_checkpoint())
            except CheckpointError as e:
                return _fail("plan", e)
        prediction = (
            oracle(sample)
            if args.oracle
            else load_model(args.ckpt, args.device)(tool_depth, parts_depth, camera)
        )
        plan = make_plan(
            prediction,
            parts_depth,
            camera,
            tool_depth,
            Gripper(opening=args.gripper_opening),
            np.deg2rad(args.snap_tolerance),
        )
    except (InputError, PerceptionError, PredictionError) as e:
        return _fail("plan", e)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(dumps(plan.to_dict()) + "\n")
    print(f"wrote {args.out}")
    if args.picture:
        mm = np.clip(np.rint(parts_depth * 1000.0), 0, 65535).astype(np.uint16)
        write_picture(args.picture, plan, mm, camera, prediction.boxes)
        print(f"wrote {args.picture}")
    for problem in plan.problems:
        print(f"tcrobot plan: warning: {problem}", file=sys.stderr)
    return 0 if plan.feasible else 1


def run_sim(args: argparse.Namespace) -> int:
    from .trials import ORACLE, built_line, markdown_table, report, run_trials, tasks_of

    sources = ([ORACLE] if args.oracle else []) + list(args.ckpt)
    if not sources:
        return _fail("sim", "give --oracle and/or one or more --ckpt FILE")
    from .prediction import PredictionError, load_model

    for ckpt in args.ckpt:
        if not Path(ckpt).is_file():
            return _fail("sim", f"{ckpt}: no such checkpoint")
        try:  # here, not first in a worker, where a bad checkpoint would respawn it forever
            load_model(ckpt, args.device)
        except PredictionError as e:
            return _fail("sim", e)
    try:
        workers = (os.cpu_count() or 1) if args.workers == "auto" else int(args.workers)
    except ValueError:
        return _fail("sim", f"--workers {args.workers!r} is not a number or 'auto'")
    if workers < 1 or (args.limit is not None and args.limit < 1):
        return _fail("sim", "--workers and --limit must be at least 1")
    from tcgen.shards import DatasetError

    spec = args.shards.split(",") if "," in args.shards else args.shards
    try:
        tasks = tasks_of(
            spec,
            args.limit,
            args.allow_incomplete,
            lambda m: print(f"tcrobot sim: warning: {m}", file=sys.stderr),
        )
    except (FileNotFoundError, ValueError, DatasetError) as e:
        return _fail("sim", e)
    start = time.perf_counter()
    rows = run_trials(
        tasks,
        sources,
        min(workers, len(tasks)),
        Gripper(opening=args.gripper_opening),
        np.deg2rad(args.snap_tolerance),
        args.strict,
        progress=True,
        device=args.device,
        pictures=args.pictures,
    )
    result = report(rows, sources)
    result_runs = result.get("runs", [result])
    for run in result_runs:
        run["wall_s"] = round(time.perf_counter() - start, 2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(dumps(result) + "\n")
    table = markdown_table(result_runs)
    args.out.with_suffix(".md").write_text(table)
    print(table, end="")
    print(f"wrote {args.out} and {args.out.with_suffix('.md')}")
    for run in result_runs:
        print(built_line(run))
    errors = [e for run in result_runs for e in run["errors"]]
    if errors:
        first = errors[0]
        return _fail(
            "sim",
            f"{len(errors)} trial(s) not run, listed under errors in {args.out}; the first: "
            f"{first['shard']} scene {first['scene_index']}: {first['error']}",
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
