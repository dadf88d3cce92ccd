"""Planning and simulation time per sample, without a model (the oracle's prediction).

    .venv/bin/python bench/plan_speed.py [--n 30] [--resolutions 320x240,640x480]

Planning is `tcrobot.make_plan` from the parts depth and camera, the tool depth included (its
outline); simulation is `tcrobot.sim.execute`: the pybullet workcell loaded with the scene,
both picks and places with their collision checks, and the IoU by manifold3d booleans; scene is
tcgen rebuilding the sample from its seed, which `tcrobot sim` does before each execution.
One process; the CPU-time column is what one core delivers when other processes share the
machine. The goal is planning under 50 ms per sample.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from functools import partial

os.environ.setdefault("LP_NUM_THREADS", "1")  # one core, as a sim worker process has

import numpy as np
from tcgen import GeneratorConfig
from tcgen.config import parse_resolution
from tcgen.generate import generate_scene
from tcrobot import PerceptionError, make_plan, oracle
from tcrobot.sim import execute


def _timed(fn, items):
    wall, cpu, out = [], [], []
    for item in items:
        w, c = time.perf_counter(), time.process_time()
        out.append(fn(item))
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return np.array(wall) * 1000, np.array(cpu) * 1000, out


def _row(name: str, wall: np.ndarray, cpu: np.ndarray) -> str:
    return (
        f"  {name:<6} {wall.mean():7.1f} ms/sample wall (median {np.median(wall):.1f}, "
        f"max {wall.max():.1f}), {cpu.mean():.1f} ms CPU"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--resolutions", default="320x240,640x480")
    ap.add_argument("--seed", type=int, default=2024)
    args = ap.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}, load {os.getloadavg()[0]:.1f}"
    )
    for res in args.resolutions.split(","):
        config = GeneratorConfig(resolution=parse_resolution(res))
        generate_scene(config, args.seed + 1, 0)  # warm-up: GL context, imports
        gen_wall, gen_cpu, scenes = _timed(
            partial(generate_scene, config, args.seed), range(args.n)
        )
        s0 = scenes[0].sample
        execute(scenes[0], make_plan(oracle(s0), s0.parts_depth, s0.camera))  # warm-up

        def plan(scene):
            s = scene.sample
            try:
                return make_plan(oracle(s), s.parts_depth, s.camera, s.tool_depth)
            except PerceptionError:  # a part too thin to see: timed all the same
                return None

        plan_wall, plan_cpu, plans = _timed(plan, scenes)
        pairs = [(sc, p) for sc, p in zip(scenes, plans, strict=True) if p is not None]
        sim_wall, sim_cpu, outcomes = _timed(lambda sp: execute(*sp), pairs)
        rate = sum(o.success for o in outcomes) / len(scenes)
        print(f"\n{res} (kinect noise), {args.n} samples, oracle success {100 * rate:.0f}%")
        print(_row("plan", plan_wall, plan_cpu))
        print(_row("sim", sim_wall, sim_cpu))
        print(_row("scene", gen_wall, gen_cpu) + " (tcgen remaking it, before each sim)")


if __name__ == "__main__":
    main()
