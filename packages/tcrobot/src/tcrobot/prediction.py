"""What the planner needs from a model: the chosen pair, its boxes, attach points and rotations.

The planner codes against this small dataclass, not against tcmodel, so that the sample's own
labels (`--oracle`), a checkpoint (`--ckpt`) and any other source go through one path. tcmodel
is imported lazily, only by `load_model`, so the oracle works without torch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from tcgen import Camera, Sample


class PredictionError(ValueError):
    """A prediction the planner cannot use (no pair, no boxes)."""


@dataclass
class Prediction:
    """One scored pair of parts, in the parts image's pixels and the camera frame.

    `boxes` holds every detected part (x1, y1, x2, y2); `pair` indexes it. `quaternions` are
    (x, y, z, w), camera frame, each turning its part from its table pose to its pose in the
    reference tool as that lies in the tool scene. `attach_xyz` (camera frame) is the oracle's
    and a table-frame model's (which regresses the point in 3D); without it the planner
    estimates the 3D point from the pixel and the depth.
    """

    boxes: np.ndarray  # (n, 4)
    pair: tuple[int, int]
    score: float
    attach_uv: np.ndarray  # (2, 2)
    quaternions: np.ndarray  # (2, 4)
    attach_xyz: np.ndarray | None = None  # (2, 3)
    tool_box: np.ndarray | None = None  # (4,) in the tool image, for the picture

    def __post_init__(self) -> None:
        self.boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 4)
        self.pair = (int(self.pair[0]), int(self.pair[1]))
        self.attach_uv = np.asarray(self.attach_uv, dtype=np.float64).reshape(2, 2)
        q = np.asarray(self.quaternions, dtype=np.float64).reshape(2, 4)
        norm = np.linalg.norm(q, axis=1, keepdims=True)
        if not np.all(norm > 1e-9):
            raise PredictionError("a predicted quaternion is zero")
        self.quaternions = q / norm
        if self.attach_xyz is not None:
            self.attach_xyz = np.asarray(self.attach_xyz, dtype=np.float64).reshape(2, 3)
        if self.tool_box is not None:
            self.tool_box = np.asarray(self.tool_box, dtype=np.float64).reshape(4)
        n = len(self.boxes)
        if self.pair[0] == self.pair[1] or not all(0 <= k < n for k in self.pair):
            raise PredictionError(f"pair {list(self.pair)} does not index {n} part box(es)")


def oracle(sample: Sample, pair: tuple[int, int] | None = None) -> Prediction:
    """The sample's own labels as a prediction: the target pair (or another construction)."""
    label = sample.target if pair is None else sample.pair(*pair)
    if label.quaternions is None or label.attach_uv is None:
        raise PredictionError(f"pair {label.parts} is no construction: it has no geometry")
    return Prediction(
        boxes=np.array([p.box for p in sample.parts], dtype=np.float64),
        pair=(label.parts[0], label.parts[1]),
        score=label.fitness,
        attach_uv=label.attach_uv,
        quaternions=label.quaternions,
        attach_xyz=label.attach_xyz,
        tool_box=np.asarray(sample.tool.box, dtype=np.float64),
    )


def from_tcmodel(result: Any) -> Prediction:
    """The top-scored pair of a `tcmodel.predict.Result` (or its `Prediction`).

    A table-frame model's attach points come in 3D as it regressed them; an older model's
    `attach_xyz` is the surface seen at the attach pixel, not the cut face's centre, so it is
    not used (the planner estimates the point from the pixel).
    """
    p = getattr(result, "prediction", result)
    scores = np.asarray(p.scores, dtype=np.float64)
    if len(scores) == 0 or len(p.part_boxes) < 2:
        raise PredictionError("the model found no pair of parts")
    k = int(np.argmax(scores))
    return Prediction(
        boxes=np.asarray(p.part_boxes),
        pair=(int(p.pairs[k][0]), int(p.pairs[k][1])),
        score=float(scores[k]),
        attach_uv=np.asarray(p.attach_uv[k]),
        quaternions=np.asarray(p.quaternions[k]),
        attach_xyz=None if p.attach_xyz is None else np.asarray(p.attach_xyz[k]),
        tool_box=np.asarray(p.tool_box),
    )


Predict = Callable[[np.ndarray, np.ndarray, Camera], Prediction]


def load_model(ckpt: str, device: str = "cpu") -> Predict:
    """A function (tool_depth, parts_depth, camera) -> Prediction from a tcmodel checkpoint."""
    import tcmodel.predict  # torch is loaded only here

    try:
        predictor = tcmodel.predict.load(ckpt, device=device)
    except (ValueError, OSError, RuntimeError, KeyError) as e:  # tcmodel's CheckpointError too
        raise PredictionError(f"cannot use checkpoint {ckpt}: {e}") from e

    def predict(tool_depth: np.ndarray, parts_depth: np.ndarray, camera: Camera) -> Prediction:
        return from_tcmodel(predictor.predict(tool_depth, parts_depth, camera))

    return predict
