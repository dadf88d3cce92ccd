"""How often tools and parts are symmetric, whether every listed symmetry holds, whether any
principal-axis flip that holds is missed, and what the search costs per object.

    .venv/bin/python bench/symmetry_check.py [--tables 60] [--seed 5]

Tables are drawn as the generator draws them (tool, cut, candidates), so the objects are the
ones samples label. Every listed turn, and the axis at three angles, is checked with an exact
self-IoU; every 180-degree turn about a principal axis through the centre of volume with a
self-IoU >= the threshold must be covered by the listed symmetry.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation
from tcgen.config import GeneratorConfig
from tcgen.library import tool_library
from tcgen.symmetry import covers, find_symmetry, principal_frame, self_iou
from tcgen.table import draw_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tables", type=int, default=60)
    ap.add_argument("--seed", type=int, default=5)
    args = ap.parse_args()
    config, library = GeneratorConfig(), tool_library(None)
    threshold = config.symmetry_iou
    counts = {"objects": 0, "round": 0, "turns": 0, "none": 0}
    tools_flipped = listed_failing = missed = flips_holding = 0
    seconds = []
    for k in range(args.tables):
        rng = np.random.default_rng([args.seed, k])
        table = draw_table(
            rng,
            library.reference(rng),
            int(rng.integers(3, 7)),
            config.margin,
            config.min_fitness,
            library.other,
            library.primitive,
        )
        if table is None:
            continue
        for index, solid in enumerate([table.tool.solid, *(c.solid for c in table.candidates)]):
            start = time.perf_counter()
            sym = find_symmetry(solid, threshold)
            seconds.append(time.perf_counter() - start)
            counts["objects"] += 1
            kind = "round" if sym["axis"] is not None else "turns" if sym["turns"] else "none"
            counts[kind] += 1
            tools_flipped += index == 0 and kind != "none"
            centre = np.asarray(sym["center"])
            turns = [Rotation.from_quat(q).as_matrix() for q in sym["turns"]]
            if sym["axis"] is not None:
                a = np.asarray(sym["axis"])
                turns += [Rotation.from_rotvec(np.deg2rad(d) * a).as_matrix() for d in (13, 77)]
            listed_failing += sum(self_iou(solid, R, centre) < threshold for R in turns)
            _, axes = principal_frame(solid)
            for j in range(3):
                flip = Rotation.from_rotvec(np.pi * axes[:, j]).as_matrix()
                if self_iou(solid, flip, centre) >= threshold:
                    flips_holding += 1
                    missed += not covers(sym, flip)
    n = counts["objects"]
    print(f"{n} objects from {args.tables} tables (tools and their candidate parts)")
    print(
        f"  round (an axis): {counts['round'] / n:.0%}; finite turns only: "
        f"{counts['turns'] / n:.0%}; none: {counts['none'] / n:.0%}; "
        f"tools with a symmetry: {tools_flipped}"
    )
    print(f"  listed turns that fail self-IoU >= {threshold}: {listed_failing}")
    print(f"  principal-axis flips that hold: {flips_holding}, missed: {missed}")
    print(
        f"  search time per object: median {1000 * np.median(seconds):.1f} ms, "
        f"mean {1000 * np.mean(seconds):.1f} ms, max {1000 * np.max(seconds):.1f} ms"
    )


if __name__ == "__main__":
    main()
