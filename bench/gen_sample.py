"""Samples per second of `generate_sample` in one process, split by stage.

    .venv/bin/python bench/gen_sample.py [--n 40] [--resolutions 640x480,320x240]

Prints one table per resolution: the rate, and the milliseconds per sample spent in each stage
(mesh = building the reference tool; cut_label = cuts, candidates and IoU fitness; physics =
both pybullet scenes; render = camera choice and both depth renders; noise = both noise passes).
The rest (labels, bookkeeping) is the difference to the total. The stages are wall-clock;
the CPU-time rate is what one core delivers even when other processes share the machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("LP_NUM_THREADS", "1")  # one core, as a worker process would have

from tcgen import GeneratorConfig
from tcgen.config import parse_resolution
from tcgen.generate import generate_sample, stage_timer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--resolutions", default="640x480,320x240")
    ap.add_argument("--noise", default="kinect")
    args = ap.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}"
    )
    for res in args.resolutions.split(","):
        config = GeneratorConfig(resolution=parse_resolution(res), noise=args.noise)
        generate_sample(config, 1000, 0)  # warm-up: GL context, imports
        stages = stage_timer()
        start, cpu_start = time.perf_counter(), time.process_time()
        for i in range(args.n):
            generate_sample(config, 0, i, stages=stages)
        total = time.perf_counter() - start
        cpu = time.process_time() - cpu_start
        print(
            f"\n{res} ({args.noise} noise): {args.n / total:.2f} samples/s wall "
            f"({1000 * total / args.n:.1f} ms/sample), {args.n / cpu:.2f} samples/s per CPU "
            f"second of this process ({1000 * cpu / args.n:.1f} ms)"
        )
        for name, seconds in stages.items():
            print(f"  {name:10s} {1000 * seconds / args.n:7.1f} ms  {100 * seconds / total:5.1f} %")
        other = total - sum(stages.values())
        print(f"  {'other':10s} {1000 * other / args.n:7.1f} ms  {100 * other / total:5.1f} %")


if __name__ == "__main__":
    main()
