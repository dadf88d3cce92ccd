"""The `tcgen.Sample`: one labelled tool-construction sample, as DESIGN.md's interfaces define it.

The labels are plain dataclasses that turn into the `/sample` JSON message and back without loss;
the images ride beside them as numpy arrays in the units the shards store (depth in millimetres,
uint16, 0 = no reading; masks as uint8 instance ids, 0 = background).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, TypedDict

import numpy as np

from .camera import Camera, Pose, Quat, Vec3, depth_m

SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)  # version 1: symmetry unknown (None), framed by tcgen 0.1's camera


class Symmetry(TypedDict):
    """Every proper rotation that maps an object onto itself, in the object's own frame.

    `axis`: any turn about this axis through `center` maps it onto itself; `turns`: the other
    rotations about `center` that do, as (x, y, z, w) quaternions (with an axis, each turn stands
    for itself composed with any turn about the axis). Found by `tcgen.symmetry`.
    """

    center: Vec3
    axis: Vec3 | None
    turns: list[Quat]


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
    symmetry: Symmetry | None = None  # in the tool's own frame; None: unknown (schema 1)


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
    symmetry: Symmetry | None = None  # in the part's own frame; None: unknown (schema 1)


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
    framing: dict[str, Any] | None = None  # the config's framing ranges; None: schema 1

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
        return depth_m(self.tool_depth)

    @property
    def parts_depth_m(self) -> np.ndarray:
        return depth_m(self.parts_depth)

    def labels(self) -> dict[str, Any]:
        """The `/sample` message body: every label, in the field order of DESIGN.md."""
        return {
            "schema_version": self.schema_version,
            "generator": self.generator,
            "job_seed": self.job_seed,
            "scene_index": self.scene_index,
            "camera": asdict(self.camera),
            **({"framing": dict(self.framing)} if self.framing is not None else {}),
            "noise": dict(self.noise),
            "tool": asdict(self.tool),
            "parts": [asdict(p) for p in self.parts],
            "pairs": [asdict(p) for p in self.pairs],
        }

    @classmethod
    def from_labels(cls, labels: dict[str, Any], **images: np.ndarray) -> Sample:
        """Inverse of `labels()`; the four images are passed by name.

        A schema 1 sample reads with every symmetry None (unknown: version 1 knew only whole
        solids of revolution, about an axis through a point it did not record) and no framing.
        """
        version = labels.get("schema_version")
        if version not in READABLE_VERSIONS:
            raise ValueError(
                f"sample schema_version {version!r} is not supported "
                f"(this tcgen reads versions {', '.join(map(str, READABLE_VERSIONS))})"
            )
        cam = labels["camera"]
        tool = labels["tool"]
        parts = labels["parts"]
        if version == 1:
            parts = [{**p, "symmetry": None} for p in parts]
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
            framing=labels.get("framing"),
            tool=ToolLabel(**{**tool, "pose": Pose(**tool["pose"])}),
            parts=[PartLabel(**{**p, "pose": Pose(**p["pose"])}) for p in parts],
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
