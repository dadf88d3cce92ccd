"""Predictions in the sample's own pixels, and the Python API `load(ckpt).predict(...)`.

The model works at its preset's input size; everything returned here is mapped back to the
pixels of the depth maps given, boxes ranked by objectness and pairs ranked by fitness score.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tcgen import Camera, Pose, Sample
from tcgen.camera import depth_m

from .checkpoint import build_model, read_checkpoint
from .config import ModelConfig
from .metrics import Prediction
from .model.output import TCOutput
from .model.table import Views
from .model.transform import prepare_depth, scale_boxes, scale_intrinsics


def to_native(
    out: dict[str, Any], scale: tuple[float, float], families: Sequence[str] = ()
) -> Prediction:
    """One sample's `TCOutput.sample(s)` (input pixels) -> a `Prediction` in native pixels;
    `families` names the family term's classes, where the model has one."""
    sx, sy = scale
    box = np.array([sx, sy, sx, sy])
    uv = out["attach_uv"].numpy().astype(np.float64)
    q = out["quaternions"].numpy().astype(np.float64)
    q = np.where(q[..., 3:4] < 0, -q, q)  # canonical sign, w >= 0
    n = len(out["part_boxes"])
    return Prediction(
        tool_box=out["tool_box"].numpy()[0].astype(np.float64) / box,
        tool_score=float(out["tool_score"][0]) if "tool_score" in out else 1.0,
        part_boxes=out["part_boxes"].numpy().astype(np.float64) / box,
        part_scores=out["part_scores"].numpy().astype(np.float64)
        if "part_scores" in out
        else np.ones(n),
        pairs=out["pairs"].numpy(),
        scores=out["scores"].numpy().astype(np.float64),
        attach_uv=(uv + 0.5) / np.array([sx, sy]) - 0.5,
        quaternions=q,
        # metres in the camera frame: the same at any input size
        attach_xyz=out["attach_xyz"].numpy().astype(np.float64) if "attach_xyz" in out else None,
        families=likeliest(out["families"], families) if "families" in out else None,
    )


def likeliest(logits: torch.Tensor, families: Sequence[str]) -> list[tuple[str, float]]:
    """(N, F) family logits -> each object's likeliest family and its probability."""
    p, k = logits.float().softmax(1).max(1)
    return [(families[int(i)], round(float(q), 4)) for q, i in zip(p, k, strict=True)]


def _listed(point: np.ndarray | None) -> list[float] | None:
    return None if point is None else [float(c) for c in point]


@dataclass
class Result:
    """A prediction plus what is needed to report it: `to_dict()` is `tcmodel predict`'s JSON."""

    prediction: Prediction
    parts_depth: np.ndarray  # as given to `predict`: uint16 millimetres or float metres
    camera: Camera | None = None

    def ranked(self) -> list[dict[str, Any]]:
        p = self.prediction
        # older models' attach points are read off the depth: converted once, only for them
        depth = depth_m(self.parts_depth) if p.attach_xyz is None else None
        out = []
        for k in np.argsort(-p.scores, kind="stable"):
            item: dict[str, Any] = {
                "parts": [int(p.pairs[k][0]), int(p.pairs[k][1])],
                "score": float(p.scores[k]),
                "attach_uv": p.attach_uv[k].round(2).tolist(),
                "quaternions": p.quaternions[k].round(5).tolist(),
            }
            if p.attach_xyz is not None:
                item["attach_xyz"] = p.attach_xyz[k].round(5).tolist()
            elif self.camera is not None:  # older models: the surface seen at the pixel
                item["attach_xyz"] = [
                    _listed(self.camera.backproject(p.attach_uv[k][m], depth)) for m in range(2)
                ]
            out.append(item)
        return out

    def to_dict(self) -> dict[str, Any]:
        p = self.prediction
        out = {
            "tool": {"box": p.tool_box.round(2).tolist(), "score": float(p.tool_score)},
            "parts": [
                {"index": i, "box": b.round(2).tolist(), "score": float(s)}
                for i, (b, s) in enumerate(zip(p.part_boxes, p.part_scores, strict=True))
            ],
            "pairs": self.ranked(),
        }
        if p.families is not None:  # {"family": name, "family_p": its probability}
            for item, (name, q) in zip([out["tool"], *out["parts"]], p.families, strict=True):
                item["family"], item["family_p"] = name, q
        return out


def as_camera(camera: Camera | dict | None) -> Camera | None:
    """A `tcgen.Camera`, or the `/camera` dict of a sample made into one."""
    if isinstance(camera, dict):
        pose = camera.get("pose_world") or {"position": [0, 0, 0], "orientation": [0, 0, 0, 1]}
        return Camera(camera["width"], camera["height"], list(camera["K"]), Pose(**pose))
    return camera


def labelled_boxes(sample: Sample) -> tuple[list[int], list[list[int]]]:
    """A sample's labelled boxes as `Predictor.predict` takes them: the tool's, and the parts' in
    the labels' order (so the pairs index the labels' parts)."""
    return sample.tool.box, [p.box for p in sample.parts]


@dataclass
class ModelInput:
    """One sample made into the model's input: its two depth maps at the input size, (sx, sy)
    from native to input pixels, the intrinsics at the input size, each image's table depth,
    and the given boxes (tool (1, 4), parts (n, 4), input pixels) if any."""

    tool: torch.Tensor  # (1, h, w)
    parts: torch.Tensor  # (1, h, w)
    scale: tuple[float, float]
    K: torch.Tensor | None
    tables: tuple[float, float]
    boxes: tuple[torch.Tensor, torch.Tensor] | None


class Predictor:
    """A trained model and its config, ready to predict on depth maps of any size."""

    def __init__(
        self, model: torch.nn.Module, cfg: ModelConfig, device: str | torch.device = "cpu"
    ) -> None:
        self.model = model.to(device).eval()
        self.cfg = cfg
        self.device = torch.device(device)

    def predict(
        self,
        tool_depth: np.ndarray,
        parts_depth: np.ndarray,
        camera: Camera | dict | None = None,
        boxes: tuple[Sequence[float], Sequence[Sequence[float]]] | None = None,
    ) -> Result:
        """Depth maps (H, W), uint16 millimetres or float metres, of the same camera; with the
        camera (a `tcgen.Camera` or the `/camera` dict of a sample), attach points also come as
        camera-frame points. `boxes` (the tool's box, the parts' boxes, in the depth maps'
        pixels) replace the detections: the pairs are those boxes' pairs, in their order."""
        camera = as_camera(camera)
        out, scale = self.outputs(tool_depth, parts_depth, camera, boxes)
        return Result(to_native(out.sample(0), scale, self.cfg.families), parts_depth, camera)

    def outputs(
        self,
        tool_depth: np.ndarray,
        parts_depth: np.ndarray,
        camera: Camera | dict | None = None,
        boxes: tuple[Sequence[float], Sequence[Sequence[float]]] | None = None,
    ) -> tuple[TCOutput, tuple[float, float]]:
        """`predict`'s forward, before the mapping back: the model's own output (at the input
        size, the per-object geometry included) and (sx, sy), which multiply the depth maps'
        pixel coordinates into the input's."""
        x = self.prepare(tool_depth, parts_depth, camera, boxes)
        return self.forward([x]), x.scale

    def prepare(
        self,
        tool_depth: np.ndarray,
        parts_depth: np.ndarray,
        camera: Camera | dict | None = None,
        boxes: tuple[Sequence[float], Sequence[Sequence[float]]] | None = None,
    ) -> ModelInput:
        """One sample's depth maps, camera and boxes (as `predict` takes them) at the model's
        input size."""
        camera = as_camera(camera)
        cfg = self.cfg
        tool, scale, tool_table = prepare_depth(
            depth_m(tool_depth), cfg.input_size, cfg.depth_scale, cfg.holes_on_table
        )
        parts, _, parts_table = prepare_depth(
            depth_m(parts_depth), cfg.input_size, cfg.depth_scale, cfg.holes_on_table
        )
        K = None if camera is None else scale_intrinsics(camera.intrinsics, *scale)
        given = None
        if boxes is not None:
            tool_box = torch.tensor(boxes[0], dtype=torch.float32).reshape(1, 4)
            part_boxes = torch.tensor(boxes[1], dtype=torch.float32).reshape(-1, 4)
            if len(part_boxes) < 2:
                raise ValueError(f"a pair needs two part boxes; got {len(part_boxes)}")
            given = scale_boxes(tool_box, *scale), scale_boxes(part_boxes, *scale)
        return ModelInput(tool, parts, scale, K, (tool_table, parts_table), given)

    def prepare_sample(self, sample: Sample, gt_boxes: bool = False) -> ModelInput:
        """`prepare` of one sample; `gt_boxes` with its labelled boxes, as `predict_sample`."""
        boxes = labelled_boxes(sample) if gt_boxes else None
        return self.prepare(sample.tool_depth, sample.parts_depth, sample.camera, boxes)

    @torch.inference_mode()
    def forward(self, inputs: Sequence[ModelInput]) -> TCOutput:
        """One forward of several prepared samples, their outputs listed sample after sample
        (`TCOutput`): on a CPU a batch of 4 to 16 costs 10-20 % less a sample than one at a time.
        The samples all have a camera or none has, and boxes all or none."""
        if not inputs:
            raise ValueError("a forward needs at least one prepared sample")
        with_camera = {x.K is not None for x in inputs}
        with_boxes = {x.boxes is not None for x in inputs}
        if len(with_camera) != 1 or len(with_boxes) != 1:
            raise ValueError(
                "a batch's samples all have a camera or none has, and all have boxes or none has"
            )
        device = self.device
        views = None
        if inputs[0].K is not None:
            K = torch.stack([x.K for x in inputs]).to(device)
            tables = torch.tensor([x.tables for x in inputs]).to(K)
            views = Views(K, K, tables[:, 0], tables[:, 1])
        given = None
        if inputs[0].boxes is not None:
            given = (
                [x.boxes[0].to(device) for x in inputs],
                [x.boxes[1].to(device) for x in inputs],
            )
        tool = torch.stack([x.tool for x in inputs]).to(device)
        parts = torch.stack([x.parts for x in inputs]).to(device)
        return self.model(tool, parts, boxes=given, views=views)

    def predict_sample(self, sample: Sample, gt_boxes: bool = False) -> Result:
        """The prediction on one sample; `gt_boxes` on its labelled boxes, not detected ones."""
        boxes = labelled_boxes(sample) if gt_boxes else None
        return self.predict(sample.tool_depth, sample.parts_depth, sample.camera, boxes)


def load(
    ckpt: str | Path, device: str | torch.device = "cpu", variant: str | None = None
) -> Predictor:
    """A `Predictor` from a checkpoint file (`tcmodel train`'s last.pt or best.pt)."""
    state = read_checkpoint(ckpt, variant)
    return Predictor(build_model(state), state["config"], device)
