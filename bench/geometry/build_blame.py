"""Which of a model's geometry outputs keeps its right pairs from being built: the target pair
on the labels' boxes, planned and executed in pybullet five ways, with the model's rotations
and attach pixels each swapped for the labels' in turn.

    .venv/bin/python bench/geometry/build_blame.py --ckpt datasets/checkpoints/default/model.pt \
        --shards /work/runs/ref3/data/test --limit 200 --out blame.json

The labels' rotations and attach pixels are those of the symmetric equivalent nearest the
model's rotations (as `tcmodel eval` scores them), so a swap never turns a part into a twin the
model did not choose. The ways:

- `model`: the model's rotations and attach pixels;
- `labels' rotations`: the labels' rotations, the model's attach pixels;
- `labels' attach`: the model's rotations, the labels' attach pixels;
- `labels' pixels`: both from the labels, the 3D attach points estimated from the pixels as
  for a model (what the planner's estimate costs);
- `oracle`: `tcrobot sim --oracle`, the labels with their 3D attach points;
- `labels' tool rotation` and `labels' part rotations`, each with the model's 3D attach
  points: a pair's rotation is R_tool R_k^T (the tool's rotation in the camera frame, the
  part's), so these swap only one side of it for the label's (the equivalent under the tool's
  or the part's own turns nearest the model's), which tells the tool's errors from the parts'.

Pair choice and detection are out of it: each way plans the target pair on the labels' boxes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter

import numpy as np
from scipy.spatial.transform import Rotation
from tcgen.shards import ShardReader
from tcmodel.metrics import Prediction as ModelPrediction
from tcmodel.metrics import nearest_label
from tcmodel.predict import labelled_boxes, load, to_native
from tcmodel.symmetry import METRIC_AXIS_STEPS, Symmetry
from tcrobot.perception import PerceptionError
from tcrobot.plan import make_plan
from tcrobot.prediction import Prediction, PredictionError, oracle
from tcrobot.sim import execute
from tcrobot.trials import rebuilt_scene, tasks_of

WAYS = (
    "model",
    "model, 3D attach",
    "labels' rotations",
    "labels' rotations, model's 3D attach",
    "labels' attach",
    "labels' pixels",
    "labels' own pixels",
    "labels' equivalent in 3D",
    "oracle",
    "labels' tool rotation",
    "labels' part rotations",
)


def target_geometry(p: ModelPrediction, sample) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The model's (2, 4) quaternions, (2, 2) attach pixels and (2, 3) attach points (None for
    a model without them) for the target pair, in the order of the label's parts."""
    position = {p.index: k for k, p in enumerate(sample.parts)}
    t0, t1 = (position[i] for i in sample.target.parts)
    for k, (a, b) in enumerate(p.pairs):
        if {int(a), int(b)} == {t0, t1}:
            order = [0, 1] if int(a) == t0 else [1, 0]
            q = np.asarray(p.quaternions[k], dtype=np.float64)[order]
            xyz = None if p.attach_xyz is None else p.attach_xyz[k][order]
            return q, np.asarray(p.attach_uv[k], dtype=np.float64)[order], xyz
    raise ValueError("the target pair is not among the labels' boxes' pairs")


def nearest_equivalent(sample, q: np.ndarray) -> tuple[np.ndarray, ...]:
    """The labels' (2, 4) quaternions, (2, 2) attach pixels, (2, 3) attach points and (2,)
    rotation errors (degrees) of the equivalent nearest the rotations `q`, in the order of the
    label's parts."""
    parts = {p.index: p for p in sample.parts}
    match, uv = nearest_label(sample, [parts[i] for i in sample.target.parts], [0, 1], q)
    return match.quaternions, uv, match.points, match.rot_deg


def nearest_turn(orientation, symmetry: Symmetry | None, seen: np.ndarray) -> np.ndarray:
    """(3, 3): the object's labelled rotation under its own turns nearest the rotation `seen`."""
    label = Rotation.from_quat(orientation)
    turns = label if symmetry is None else label * symmetry.rotations(METRIC_AXIS_STEPS)
    miss = (Rotation.from_matrix(seen).inv() * turns).magnitude()
    return np.atleast_3d(turns.as_matrix()).reshape(-1, 3, 3)[int(np.argmin(miss))]


def one_side(out, sample) -> dict[str, np.ndarray]:
    """The target pair's (2, 4) quaternions with the labels' tool rotation and the model's
    parts', and the other way round, in the order of the label's parts; `out` is the model's
    output on the labels' boxes."""
    tool = out.objects.tool_rotations[0].double().numpy()
    position = {p.index: k for k, p in enumerate(sample.parts)}
    parts = [position[i] for i in sample.target.parts]
    seen = [out.objects.part_rotations[k].double().numpy() for k in parts]
    tool_label = nearest_turn(
        sample.tool.pose.orientation, Symmetry.parse(sample.tool.symmetry), tool
    )
    part_labels = [
        nearest_turn(sample.parts[k].pose.orientation, Symmetry.parse(sample.parts[k].symmetry), r)
        for k, r in zip(parts, seen, strict=True)
    ]

    def quaternions(t: np.ndarray, rs: list[np.ndarray]) -> np.ndarray:
        return Rotation.from_matrix(np.stack([t @ r.T for r in rs])).as_quat()

    return {
        "labels' tool rotation": quaternions(tool_label, seen),
        "labels' part rotations": quaternions(tool, part_labels),
    }


def ways(sample, model: tuple, label: tuple) -> dict[str, Prediction]:
    """The predictions of one sample's target pair; `model` and `label` are each (quaternions,
    attach pixels, attach points)."""
    base = oracle(sample)
    position = {p.index: k for k, p in enumerate(sample.parts)}
    pair = tuple(position[i] for i in sample.target.parts)
    (q_m, uv_m, xyz_m), (q_l, uv_l, xyz_l) = model, label

    def of(q, uv, xyz=None) -> Prediction:
        return Prediction(base.boxes, pair, 1.0, uv, q, attach_xyz=xyz, tool_box=base.tool_box)

    out = {
        "model": of(q_m, uv_m),
        "labels' rotations": of(q_l, uv_m),
        "labels' attach": of(q_m, uv_l),
        "labels' pixels": of(q_l, uv_l),
        "labels' own pixels": of(base.quaternions, base.attach_uv),
        "labels' equivalent in 3D": of(q_l, uv_l, xyz_l),
        "oracle": base,
    }
    if xyz_m is not None:
        out["model, 3D attach"] = of(q_m, uv_m, xyz_m)
        out["labels' rotations, model's 3D attach"] = of(q_l, uv_m, xyz_m)
    return out


def trial(scene, prediction: Prediction) -> tuple[bool, float, str | None]:
    sample = scene.sample
    try:
        plan = make_plan(prediction, sample.parts_depth, sample.camera)
    except (PerceptionError, PredictionError) as e:
        return False, 0.0, f"no plan: {e}"
    outcome = execute(scene, plan)
    return outcome.success, outcome.iou, outcome.reason


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--shards", required=True)
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    predictor = load(a.ckpt)
    rows, start = [], time.perf_counter()
    readers: dict[str, ShardReader] = {}
    tasks = tasks_of(a.shards, a.limit)
    for n, (shard, k) in enumerate(tasks, 1):
        reader = readers.setdefault(shard, ShardReader(shard))
        sample = reader[k]
        scene = rebuilt_scene(reader, sample)
        boxes = labelled_boxes(sample)
        out, scale = predictor.outputs(sample.tool_depth, sample.parts_depth, sample.camera, boxes)
        model = target_geometry(to_native(out.sample(0), scale), sample)
        q_label, uv_label, xyz_label, rot = nearest_equivalent(sample, model[0])
        row = {
            "shard": shard,
            "scene_index": k,
            "target_fitness": sample.target.fitness,
            "rot_deg": [round(float(r), 2) for r in rot],
            "attach_px": [round(float(d), 2) for d in np.linalg.norm(model[1] - uv_label, axis=1)],
        }
        if model[2] is not None:
            miss = np.linalg.norm(model[2] - xyz_label, axis=1)
            row["attach_mm"] = [round(1000 * float(d), 1) for d in miss]
        label = (q_label, uv_label, xyz_label)
        predictions = ways(scene.sample, model, label)
        base = predictions["oracle"]
        for name, q in one_side(out, sample).items():
            predictions[name] = Prediction(
                base.boxes, base.pair, 1.0, model[1], q, attach_xyz=model[2], tool_box=base.tool_box
            )
        for name, prediction in predictions.items():
            success, iou, reason = trial(scene, prediction)
            row[name] = {"success": success, "iou": round(iou, 4), "reason": reason}
        rows.append(row)
        if n % 20 == 0 or n == len(tasks):
            built = Counter(w for r in rows for w in WAYS if r.get(w, {}).get("success"))
            line = ", ".join(f"{w} {built[w]}" for w in WAYS)
            took = time.perf_counter() - start
            print(f"{n}/{len(tasks)} ({took:.0f} s): {line}", file=sys.stderr)
    summary = {w: sum(bool(r.get(w, {}).get("success")) for r in rows) for w in WAYS}
    with open(a.out, "w") as f:
        json.dump({"ckpt": a.ckpt, "samples": len(rows), "built": summary, "rows": rows}, f)
    print(json.dumps({"samples": len(rows), "built": summary}))


if __name__ == "__main__":
    main()
