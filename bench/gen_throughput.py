"""Generation throughput: samples/s with 1 worker and with all workers, scaling efficiency, and
bytes per sample on disk, through the same `run_job` that `tcgen shard` uses.

    .venv/bin/python bench/gen_throughput.py [--n 60] [--resolution 640x480] [--json out.json]

Two rates per run: `wall` includes starting the worker processes; `steady` is measured between
the first and the last sample to arrive, which is what a long job sees. Runs are made with the
runner's default threads (a lone worker's renderer may use every core) and with one thread per
worker (pure process scaling). `machine_ceiling` is the efficiency the same number of processes
reach on a pure-Python busy loop: on shared or hyperthreaded vCPUs it is well below 1 and bounds
what any generator can show there.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

from tcgen.config import GeneratorConfig, parse_resolution
from tcgen.jobs import THREAD_VARS, Progress, default_workers, run_job
from tcgen.shards import DEFAULT_ZSTD_LEVEL


def _burn(_: int) -> float:
    t = time.perf_counter()
    x = 0
    for i in range(5_000_000):
        x += i
    return time.perf_counter() - t


def machine_ceiling(workers: int) -> float:
    """Parallel efficiency of `workers` processes on a busy loop (1.0 = perfect)."""
    with mp.get_context("spawn").Pool(workers) as pool:
        pool.map(_burn, range(workers))  # warm up
        one = min(pool.map(_burn, [0])[0] for _ in range(3))
        t = time.perf_counter()
        pool.map(_burn, range(workers * 3), chunksize=1)
        return round(one * 3 / (time.perf_counter() - t), 3)


def measure(
    n: int, workers: int, config: GeneratorConfig, shard_size: int, level: int, sample_fn: str
) -> dict[str, Any]:
    arrivals: list[float] = []

    def progress(p: Progress) -> None:
        while len(arrivals) < p.generated:
            arrivals.append(time.perf_counter())

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        result = run_job(
            Path(d) / "job",
            n,
            config,
            seed=0,
            shard_size=shard_size,
            workers=workers,
            progress=progress,
            zstd_level=level,
            sample_fn=sample_fn,
        )
        wall = time.perf_counter() - t0
        size = sum(e.bytes for e in result.manifest.shards)
    skip = min(len(arrivals) - 2, max(1, workers))  # the first samples include start-up
    steady = (len(arrivals) - 1 - skip) / (arrivals[-1] - arrivals[skip])
    return {
        "workers": workers,
        "n": n,
        "wall_s": round(wall, 2),
        "wall_samples_per_s": round(n / wall, 3),
        "steady_samples_per_s": round(steady, 3),
        "bytes_per_sample": round(size / n),
    }


def runs_with(env: dict[str, str], *args: Any, workers: list[int]) -> dict[str, Any]:
    saved = {v: os.environ.get(v) for v in env}
    os.environ.update(env)
    try:
        runs = [measure(args[0], w, *args[1:]) for w in workers]
    finally:
        for v, old in saved.items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old
    one, many = runs[0], runs[-1]

    def eff(key: str) -> float:
        return round(many[key] / (many["workers"] * one[key]), 3)

    return {
        "runs": runs,
        "scaling_efficiency_steady": eff("steady_samples_per_s"),
        "scaling_efficiency_wall": eff("wall_samples_per_s"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=60, help="samples per run")
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument("--noise", default="kinect")
    ap.add_argument("--workers", type=int, default=default_workers(), help="the 'all' run")
    ap.add_argument("--zstd-level", type=int, default=DEFAULT_ZSTD_LEVEL)
    ap.add_argument("--sample-fn", default="tcgen.generate:generate_sample")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()
    config = GeneratorConfig(resolution=parse_resolution(args.resolution), noise=args.noise)
    job = (args.n, config, max(1, args.n // 4), args.zstd_level, args.sample_fn)
    workers = sorted({1, args.workers})
    out: dict[str, Any] = {
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "system": platform.platform(),
        },
        "machine_ceiling": machine_ceiling(args.workers),
        "config": config.to_dict(),
        "zstd_level": args.zstd_level,
        "default_threads": runs_with({}, *job, workers=workers),
        "one_thread_per_worker": runs_with({v: "1" for v in THREAD_VARS}, *job, workers=workers),
    }
    print(json.dumps(out, indent=1))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
