"""Does the mirror image vote? Each sample is run on the labels' boxes as it is and mirrored
(both scenes flipped left to right, the boxes and the camera's cx with them, one forward for
the two), and the pair choice is scored on its logits, on the mirror's, and on their mean:

    .venv/bin/python bench/pairs/mirror_vote.py --ckpt RUN/refit.pt --shards data/val_fit \
        [--samples 2000]

A flipped table scene is a scene of mirrored objects, which the pair choice should rank alike
(a mirrored tool is rebuilt by the mirrored parts); where the two views disagree, their mean
is a second opinion that costs one more forward at prediction time and none in training.
Prints ATS and ATS-T(0.9) for each and how often the two views' top pairs agree.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from tcgen import Camera, Sample
from tcmodel.evaluate import iter_samples
from tcmodel.predict import Predictor, load
from tcmodel.refit import is_target

CONFIDENT = 0.9


def mirrored_camera(camera: Camera) -> Camera:
    """The camera of the images flipped left to right: its principal point flipped with them."""
    K = list(camera.K)
    K[2] = camera.width - 1 - K[2]
    return Camera(camera.width, camera.height, K, camera.pose_world)


def mirrored_box(box: list[int], width: int) -> list[int]:
    """An inclusive-exclusive box (x1, y1, x2, y2) in the flipped image."""
    return [width - box[2], box[1], width - box[0], box[3]]


def both_views(predictor: Predictor, s: Sample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pair logits of the sample and of its mirror image, and which pair is the target."""
    w = s.camera.width
    mirror = (mirrored_box(s.tool.box, w), [mirrored_box(p.box, w) for p in s.parts])
    inputs = [
        predictor.prepare_sample(s, gt_boxes=True),
        predictor.prepare(
            s.tool_depth[:, ::-1], s.parts_depth[:, ::-1], mirrored_camera(s.camera), mirror
        ),
    ]
    out = predictor.forward(inputs)
    first = out.owner == 0
    right = is_target([s], out.pairs[first], out.owner[first]).numpy()
    logits = out.logits.numpy()
    return logits[first.numpy()], logits[~first.numpy()], right


def scores(rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]], which: str) -> dict[str, float]:
    """ATS and ATS-T(0.9), in %, of the logits as they are, mirrored, or their mean."""
    right_top = confident = 0
    for a, b, right in rows:
        logits = {"as is": a, "mirrored": b, "mean": (a + b) / 2}[which]
        p = np.exp(logits - logits.max())
        top = int(np.argmax(logits))
        right_top += bool(right[top])
        confident += bool(right[top]) and p[top] / p.sum() > CONFIDENT
    return {"ats": 100 * right_top / len(rows), "ats_t0.9": 100 * confident / len(rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--shards", required=True)
    ap.add_argument("--samples", type=int, default=2000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    predictor = load(args.ckpt)
    rows = [both_views(predictor, s) for s in iter_samples(args.shards, args.samples)]
    report = {which: scores(rows, which) for which in ("as is", "mirrored", "mean")}
    report["top_pairs_agree"] = 100 * float(np.mean([a.argmax() == b.argmax() for a, b, _ in rows]))
    report["samples"] = len(rows)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
