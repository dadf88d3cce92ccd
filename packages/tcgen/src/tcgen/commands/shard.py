"""`tcgen shard --n N --out DIR`: generate N samples into MCAP shards, in parallel, resumably.

Every argument is checked before anything is written, so a bad one exits with status 2 and
leaves the disk as it was.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..config import ConfigError, GeneratorConfig
from .options import add_generator_options, config_from_args

FLAG = {
    "parts": "--parts",
    "camera": "--camera",
    "resolution": "--resolution",
    "noise": "--noise",
    "meshes": "--meshes",
    "renderer": "--renderer",
    "max_distance": "--max-distance",
    "frame_slack": "--frame-slack",
    "scatter": "--scatter",
    "symmetry_iou": "--symmetry-iou",
}


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "shard",
        help="generate samples into MCAP shards (parallel, resumable)",
        description="Generate samples 0..N-1 into shards in DIR. Run it again with the same "
        "arguments to resume an interrupted job: finished shards are kept.",
    )
    p.add_argument("--n", required=True, type=str, help="number of samples")
    p.add_argument("--out", required=True, type=Path, help="job directory")
    p.add_argument("--shard-size", default="100", help="samples per shard (default 100)")
    p.add_argument("--seed", default="0", help="job seed (default 0)")
    p.add_argument(
        "--workers",
        default="auto",
        help="worker processes, or 'auto' = cores (Ray: shard tasks at once; auto = its CPUs)",
    )
    add_generator_options(p)
    p.add_argument("--backend", default="local", help="local (default) or ray")
    p.add_argument("--ray-address", default=None, help="Ray cluster to join (default: start one)")
    p.add_argument("--recycle-after", default="500", help="samples per worker before a fresh one")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--sample-fn", default=None, help=argparse.SUPPRESS)  # tests: module:function
    p.set_defaults(func=run)


class UsageError(Exception):
    def __init__(self, flag: str, message: str) -> None:
        super().__init__(f"{flag}: {message}")


def positive(flag: str, value: str) -> int:
    """`value` as a whole number >= 1, or UsageError naming the flag."""
    try:
        v = int(value)
    except ValueError:
        raise UsageError(flag, f"{value!r} is not a whole number") from None
    if v < 1:
        raise UsageError(flag, f"must be at least 1, got {v}")
    return v


def job_size(args: argparse.Namespace) -> tuple[int, int, int]:
    """--n, --shard-size and --seed of a job (shard, jobs submit), or UsageError naming the flag."""
    n = positive("--n", args.n)
    shard_size = positive("--shard-size", args.shard_size)
    try:
        seed = int(args.seed)
    except ValueError:
        raise UsageError("--seed", f"{args.seed!r} is not a whole number") from None
    if not 0 <= seed < 2**63:
        raise UsageError("--seed", "must be between 0 and 2**63 - 1")
    return n, shard_size, seed


def generator_config(args: argparse.Namespace) -> GeneratorConfig:
    """The generator options as a config, or UsageError naming the flag that is wrong."""
    try:
        return config_from_args(args)
    except ConfigError as e:
        raise UsageError(FLAG.get(e.field, e.field), str(e).split(": ", 1)[-1]) from None
    except (TypeError, ValueError) as e:
        raise UsageError("--parts/--resolution", str(e)) from None


def parse_args(args: argparse.Namespace) -> dict[str, Any]:
    """The job's arguments, or UsageError naming the flag."""
    from ..jobs import default_workers

    n, shard_size, seed = job_size(args)
    if args.backend not in ("local", "ray"):
        raise UsageError("--backend", f"{args.backend!r} is not local or ray")
    if args.backend == "ray":
        from ..jobs_ray import INSTALL_HINT, ray_available

        if not ray_available():
            raise UsageError("--backend", INSTALL_HINT)
    elif args.ray_address:
        raise UsageError("--ray-address", "only with --backend ray")
    auto = None if args.backend == "ray" else default_workers()  # Ray: the cluster's CPUs
    workers = auto if args.workers == "auto" else positive("--workers", args.workers)
    if args.meshes is not None and not Path(args.meshes).is_dir():
        raise UsageError("--meshes", f"{args.meshes} is not a directory")
    config = generator_config(args)
    return {
        "n": n,
        "shard_size": shard_size,
        "seed": seed,
        "workers": workers,
        "config": config,
        "recycle_after": positive("--recycle-after", args.recycle_after),
    }


def run(args: argparse.Namespace) -> int:
    from ..jobs import DEFAULT_SAMPLE_FN, JobError, JobMismatchError, check_out_dir, run_job
    from ..shards import DatasetError

    try:
        job = parse_args(args)
        check_out_dir(args.out)
    except (UsageError, JobError) as e:
        print(f"tcgen shard: error: {e}", file=sys.stderr)
        return 2
    bar: Any = None

    def progress(p: Any) -> None:
        nonlocal bar
        if args.quiet:
            return
        if bar is None:  # created at the first report, so a resumed job's rate counts new work
            from tqdm import tqdm

            bar = tqdm(
                total=p.total,
                initial=p.done - p.generated,
                unit="sample",
                desc="tcgen shard",
                dynamic_ncols=True,
            )
        bar.set_postfix(shards=f"{p.shards_done}/{p.shards_total}", refresh=False)
        bar.update(p.done - bar.n)

    if args.backend == "ray":
        from functools import partial

        from ..jobs_ray import run_job_ray

        runner: Any = partial(run_job_ray, address=args.ray_address)
    else:
        runner = run_job
    try:
        result = runner(
            args.out,
            job["n"],
            job["config"],
            job["seed"],
            job["shard_size"],
            job["workers"],
            progress=progress,
            sample_fn=args.sample_fn or DEFAULT_SAMPLE_FN,
            recycle_after=job["recycle_after"],
            log=lambda m: print(m, file=sys.stderr),
        )
    except (JobMismatchError, DatasetError) as e:  # another job, or a broken manifest, in DIR
        print(f"tcgen shard: error: {e}", file=sys.stderr)
        return 2
    except JobError as e:
        print(f"tcgen shard: failed: {e}", file=sys.stderr)
        return 1
    finally:
        if bar is not None:
            bar.close()
    m = result.manifest
    size = sum(e.bytes for e in m.shards)
    rate = result.generated / result.seconds if result.seconds > 0 else 0.0
    print(
        f"{args.out}: {m.done}/{m.n} samples in {len(m.shards)} shards, "
        f"{size / max(m.done, 1) / 1000:.1f} KB/sample; this run made {result.generated} "
        f"in {result.seconds:.1f} s ({rate:.2f} samples/s)"
    )
    return 0 if result.state == "succeeded" else 1
