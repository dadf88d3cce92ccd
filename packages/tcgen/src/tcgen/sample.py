"""The `tcgen.Sample`: one labelled tool-construction sample, as DESIGN.md's interfaces define it.

The labels are plain dataclasses that turn into the `/sample` JSON message and back without loss;
the images ride beside them as numpy arrays in the units the shards store (depth in millimetres,
uint16, 0 = no reading; masks as uint8 instance ids, 0 = background).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

SCHEMA_VERSION = 1

Vec3 = list[float]
Quat = list[float]


@dataclass
class Pose:
    """Rigid pose: position in metres, orientation as a unit (x, y, z, w) quaternion."""

    position: Vec3
    orientation: Quat


@dataclass
class Camera:
    """Pinhole depth camera shared by both scenes of a sample."""

    width: int
    height: int
    K: list[float]  # row-major 3x3: fx, 0, cx, 0, fy, cy, 0, 0, 1
    pose_world: Pose  # camera-to-world, OpenCV camera axes (x right, y down, z forward)

    @property
    def intrinsics(self) -> np.ndarray:
        return np.asarray(self.K, dtype=np.float64).reshape(3, 3)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixel (u, v) of (N, 3) camera-frame points, origin at the top-left pixel's centre."""
        p = np.atleast_2d(np.asarray(points_cam, dtype=np.float64))
        K = self.intrinsics
        return np.stack(
            [K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]], axis=1
        )


@dataclass
class ToolLabel:
    """The reference tool in the tool scene, and where its two parts meet."""

    family: str
    source: str
    box: list[int]  # x1, y1, x2, y2 in pixels, inclusive-exclusive
    mask_id: int
    pose: Pose  # in the camera frame
    visible_fraction: float
    attach_xyz: Vec3  # camera frame
    attach_uv: list[float]


@dataclass
class PartLabel:
    """One candidate part in the parts scene."""

    index: int
    family: str
    source: str  # cut, substitute, rescaled, second_cut, distractor, imported
    box: list[int]
    mask_id: int
    pose: Pose  # in the camera frame
    visible_fraction: float
    symmetry: dict[str, Any] | None  # {"type": "axial", "axis": [x, y, z]} in the part's frame


@dataclass
class PairLabel:
    """One unordered pair (i, j), i < j, with its fitness and, if it is a construction, geometry."""

    parts: list[int]
    fitness: float
    target: bool
    attach_xyz: list[Vec3] | None = None  # camera frame, one per part of the pair
    attach_uv: list[list[float]] | None = None
    quaternions: list[Quat] | None = None  # camera frame: table pose -> pose in the tool


@dataclass
class Sample:
    """A reference tool scene and a parts scene seen by one camera, with every label."""

    job_seed: int
    scene_index: int
    camera: Camera
    noise: dict[str, Any]
    tool: ToolLabel
    parts: list[PartLabel]
    pairs: list[PairLabel]
    tool_depth: np.ndarray = field(repr=False)  # (H, W) uint16 millimetres
    tool_mask: np.ndarray = field(repr=False)  # (H, W) uint8 instance ids
    parts_depth: np.ndarray = field(repr=False)
    parts_mask: np.ndarray = field(repr=False)
    generator: str = ""
    schema_version: int = SCHEMA_VERSION

    @property
    def target(self) -> PairLabel:
        """The one pair with `target: true`."""
        return next(p for p in self.pairs if p.target)

    def pair(self, i: int, j: int) -> PairLabel:
        """The pair label of parts i and j, in either order."""
        key = sorted((i, j))
        found = next((p for p in self.pairs if p.parts == key), None)
        if found is None:
            raise KeyError(f"sample {self.scene_index} has no pair of parts {i} and {j}")
        return found

    @property
    def tool_depth_m(self) -> np.ndarray:
        return self.tool_depth.astype(np.float32) / 1000.0

    @property
    def parts_depth_m(self) -> np.ndarray:
        return self.parts_depth.astype(np.float32) / 1000.0

    def labels(self) -> dict[str, Any]:
        """The `/sample` message body: every label, in the field order of DESIGN.md."""
        return {
            "schema_version": self.schema_version,
            "generator": self.generator,
            "job_seed": self.job_seed,
            "scene_index": self.scene_index,
            "camera": asdict(self.camera),
            "noise": dict(self.noise),
            "tool": asdict(self.tool),
            "parts": [asdict(p) for p in self.parts],
            "pairs": [asdict(p) for p in self.pairs],
        }

    @classmethod
    def from_labels(cls, labels: dict[str, Any], **images: np.ndarray) -> Sample:
        """Inverse of `labels()`; the four images are passed by name."""
        if labels.get("schema_version") != SCHEMA_VERSION:
            raise ValueError(
                f"sample schema_version {labels.get('schema_version')!r} is not supported "
                f"(this tcgen reads version {SCHEMA_VERSION})"
            )
        cam = labels["camera"]
        tool = labels["tool"]
        return cls(
            schema_version=labels["schema_version"],
            generator=labels["generator"],
            job_seed=labels["job_seed"],
            scene_index=labels["scene_index"],
            camera=Camera(
                width=cam["width"],
                height=cam["height"],
                K=list(cam["K"]),
                pose_world=Pose(**cam["pose_world"]),
            ),
            noise=dict(labels["noise"]),
            tool=ToolLabel(**{**tool, "pose": Pose(**tool["pose"])}),
            parts=[PartLabel(**{**p, "pose": Pose(**p["pose"])}) for p in labels["parts"]],
            pairs=[PairLabel(**p) for p in labels["pairs"]],
            **images,
        )

    def images(self) -> dict[str, np.ndarray]:
        return {
            "tool_depth": self.tool_depth,
            "tool_mask": self.tool_mask,
            "parts_depth": self.parts_depth,
            "parts_mask": self.parts_mask,
        }

    def equals(self, other: Sample) -> bool:
        """Field-by-field and array-by-array equality (dataclass == cannot compare arrays)."""
        return self.labels() == other.labels() and all(
            a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
            for a, b in zip(self.images().values(), other.images().values(), strict=True)
        )
