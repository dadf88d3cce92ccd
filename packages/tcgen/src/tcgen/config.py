"""Generator configuration: every knob that changes the bytes of a sample, and its validation.

One config plus (job_seed, scene_index) determines a sample completely; shard metadata,
job manifests and the HTTP API all carry this object as a plain dict.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from .echo import ECHO_LIMIT, echo

CAMERA_PRESETS: dict[str, dict[str, float]] = {
    # fx, fy, cx, cy at the sensor's native depth resolution; `near`: the closest depth it reads
    # (metres): Kinect v1 in near mode 0.4, Kinect v2 0.5, RealSense D435 at 848x480 0.28
    "kinect_v1": {
        "width": 640, "height": 480, "fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5,
        "near": 0.4,
    },
    "kinect_v2": {
        "width": 512, "height": 424, "fx": 365.5, "fy": 365.5, "cx": 255.5, "cy": 211.5,
        "near": 0.5,
    },
    "realsense": {
        "width": 848, "height": 480, "fx": 424.0, "fy": 424.0, "cx": 423.5, "cy": 239.5,
        "near": 0.28,
    },
}  # fmt: skip
FAR_DISTANCE = 1.2  # metres: the farthest camera the default framing allows
DEFAULT_SCATTER = 0.16  # metres around the table centre where the parts are dropped
NOISE_MODELS = ("none", "gaussian", "kinect")
RENDERERS = ("egl", "pybullet")
MIN_PARTS, MAX_PARTS = 2, 6
MIN_SIDE, MAX_SIDE = 32, 4096
MAX_CAMERA_DISTANCE = 2.0  # metres; past this the 1 m table is a few dozen pixels
MAX_TILT_DEG = 30.0  # the camera's axis from straight down
MAX_SLACK = 3.0
MIN_SCATTER, MAX_SCATTER = 0.0, 0.4  # the table is 1 m across


class ConfigError(ValueError):
    """A config value the generator cannot do; `field` names the offending key."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass(frozen=True)
class GeneratorConfig:
    parts: tuple[int, int] = (3, 6)
    camera: str = "kinect_v1"
    resolution: tuple[int, int] | None = None  # (width, height); None = the camera's own
    noise: str = "kinect"
    meshes: str | None = None  # directory of user meshes (OBJ, STL, PLY, GLB)
    margin: float = 0.05  # lead of the target pair's fitness over the runner-up
    # the target must be buildable: DESIGN's robot success needs IoU >= 0.5, so a target whose
    # perfect build scores less would be a label no robot could ever satisfy
    min_fitness: float = 0.5
    renderer: str = "egl"
    # metres from the camera to the table point it looks at; None: from the sensor's `near` to
    # FAR_DISTANCE. Within it the camera stands `frame_slack` times the closest distance that
    # keeps every object of both scenes in view and deeper than `near` (tcgen.framing)
    camera_distance: tuple[float, float] | None = None
    frame_slack: tuple[float, float] = (1.0, 1.05)
    scatter: float = DEFAULT_SCATTER
    # a turn is a symmetry of an object when its volumetric self-IoU reaches this
    symmetry_iou: float = 0.95

    def __post_init__(self) -> None:
        lo, hi = self.parts
        if not (MIN_PARTS <= lo <= hi <= MAX_PARTS):
            raise ConfigError("parts", f"{lo}-{hi} is not a range within {MIN_PARTS}-{MAX_PARTS}")
        if self.camera not in CAMERA_PRESETS:
            raise ConfigError(
                "camera", f"unknown camera {echo(self.camera)}; one of {', '.join(CAMERA_PRESETS)}"
            )
        if self.resolution is not None:
            w, h = self.resolution
            if not (MIN_SIDE <= w <= MAX_SIDE and MIN_SIDE <= h <= MAX_SIDE):
                raise ConfigError(
                    "resolution", f"{w}x{h} is outside {MIN_SIDE}..{MAX_SIDE} pixels a side"
                )
        if self.noise not in NOISE_MODELS:
            raise ConfigError(
                "noise", f"unknown noise model {echo(self.noise)}; one of {', '.join(NOISE_MODELS)}"
            )
        if self.renderer not in RENDERERS:
            raise ConfigError(
                "renderer", f"unknown renderer {echo(self.renderer)}; one of {', '.join(RENDERERS)}"
            )
        if not 0.0 <= self.margin < 1.0:
            raise ConfigError("margin", f"{self.margin} is outside [0, 1)")
        if not 0.0 <= self.min_fitness < 1.0:
            raise ConfigError("min_fitness", f"{self.min_fitness} is outside [0, 1)")
        lo, hi = self.distance_range
        near = self.near_depth
        if not near <= lo <= hi <= MAX_CAMERA_DISTANCE:
            raise ConfigError(
                "camera_distance",
                f"{lo}-{hi} m is not a range within {near}-{MAX_CAMERA_DISTANCE} m "
                f"({self.camera} reads from {near} m)",
            )
        s_lo, s_hi = self.frame_slack
        if not 1.0 <= s_lo <= s_hi <= MAX_SLACK:
            raise ConfigError("frame_slack", f"{s_lo}-{s_hi} is not a range within 1-{MAX_SLACK}")
        if not MIN_SCATTER <= self.scatter <= MAX_SCATTER:
            raise ConfigError(
                "scatter", f"{self.scatter} m is outside {MIN_SCATTER}-{MAX_SCATTER} m"
            )
        if not 0.5 <= self.symmetry_iou < 1.0:
            raise ConfigError("symmetry_iou", f"{self.symmetry_iou} is outside [0.5, 1)")

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the rendered images."""
        preset = CAMERA_PRESETS[self.camera]
        return self.resolution or (int(preset["width"]), int(preset["height"]))

    @property
    def near_depth(self) -> float:
        """The closest depth the sensor reads, metres."""
        return CAMERA_PRESETS[self.camera]["near"]

    @property
    def distance_range(self) -> tuple[float, float]:
        """`camera_distance`, or the default range for this sensor."""
        return self.camera_distance or (self.near_depth, FAR_DISTANCE)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["parts"] = list(self.parts)
        d["resolution"] = list(self.resolution) if self.resolution else None
        d["camera_distance"] = list(self.camera_distance) if self.camera_distance else None
        d["frame_slack"] = list(self.frame_slack)
        return d

    def framing(self) -> dict[str, Any]:
        """The ranges a sample's camera and parts were drawn from, as its labels record them."""
        return {
            "camera_distance": list(self.distance_range),
            "frame_slack": list(self.frame_slack),
            "near_depth": self.near_depth,
            "max_tilt_deg": MAX_TILT_DEG,
            "scatter": self.scatter,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GeneratorConfig:
        """Build from a plain dict (JSON, HTTP); unknown keys are an error, not ignored."""
        known = {f.name for f in dataclasses.fields(cls)}
        for key in d:
            if key not in known:
                raise ConfigError(
                    str(key)[:ECHO_LIMIT],
                    f"unknown config key; known keys: {', '.join(sorted(known))}",
                )
        kw = dict(d)
        parsers = {
            "parts": parse_parts,
            "resolution": parse_resolution,
            "camera_distance": parse_range,
            "frame_slack": parse_range,
        }
        for key, parse in parsers.items():
            if key not in kw or (key in ("resolution", "camera_distance") and kw[key] is None):
                continue
            try:
                kw[key] = parse(kw[key])
            except ConfigError:
                raise
            except (TypeError, ValueError) as e:
                raise ConfigError(key, str(e)) from e
        return cls(**kw)


def parse_parts(value: Any) -> tuple[int, int]:
    """'3-6', '4', [3, 6] or (3, 6) -> (3, 6)."""
    if isinstance(value, str):
        lo, _, hi = value.partition("-")
        try:
            return int(lo), int(hi or lo)
        except ValueError:
            raise ConfigError("parts", f"{echo(value)} is not a range like 3-6") from None
    if _is_int(value):
        return int(value), int(value)
    return _two_ints("parts", value)


def parse_range(value: Any) -> tuple[float, float]:
    """'0.5-0.65', '0.5' or [0.5, 0.65] -> (0.5, 0.65)."""
    if isinstance(value, str):
        lo, _, hi = value.partition("-")
        try:
            return float(lo), float(hi or lo)
        except ValueError:
            raise ValueError(f"{value!r} is not a range like 0.5-0.65") from None
    lo, hi = value
    return float(lo), float(hi)


def parse_resolution(value: Any) -> tuple[int, int]:
    """'640x480' or [640, 480] -> (640, 480)."""
    if isinstance(value, str):
        w, sep, h = value.lower().partition("x")
        try:
            if not sep:
                raise ValueError
            return int(w), int(h)
        except ValueError:
            raise ConfigError("resolution", f"{echo(value)} is not WIDTHxHEIGHT") from None
    return _two_ints("resolution", value)


def _is_int(v: Any) -> bool:
    """A JSON integer: 4, or 4.0 (JSON has one number type), never 3.5, "4" or true."""
    if isinstance(v, float):
        return v.is_integer()
    return isinstance(v, int) and not isinstance(v, bool)


def _two_ints(field: str, value: Any) -> tuple[int, int]:
    """A pair given as a list must be two integers: [3.5, 4] or ["320", "240"] is refused, not
    truncated or converted (the docs promise JSON integers)."""
    if not isinstance(value, list | tuple) or len(value) != 2 or not all(map(_is_int, value)):
        raise ConfigError(field, f"{echo(value)} is not two integers")
    return int(value[0]), int(value[1])
