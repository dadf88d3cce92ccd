"""What goes on each topic of a shard, and the message codecs: Foxglove protobuf for images,
calibration and annotations (so Foxglove shows them as they are), JSON for the labels.

Channel and schema ids are fixed, so the bytes of one sample do not depend on which shard
holds it or on what was written before it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CircleAnnotation_pb2 import CircleAnnotation
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.schema import build_file_descriptor_set

from ..sample import SCHEMA_VERSION, Sample

SAMPLE_SCHEMA_NAME = "tcgen.Sample"
FRAME_ID = "camera"  # both scenes are seen by the one camera of the sample
DEPTH_ENCODING = "16UC1"  # little-endian millimetres, 0 = no reading (ROS REP 118)
MASK_ENCODING = "8UC1"  # instance ids, 0 = background
PROFILE = ""  # not a ROS bag: no MCAP profile
METADATA_NAME = "tcgen"


@dataclass(frozen=True)
class Topic:
    channel_id: int
    name: str
    schema_id: int


# (schema id, name, encoding, message encoding)
SCHEMAS: dict[int, tuple[str, str, str]] = {
    1: ("foxglove.CameraCalibration", "protobuf", "protobuf"),
    2: ("foxglove.RawImage", "protobuf", "protobuf"),
    3: ("foxglove.ImageAnnotations", "protobuf", "protobuf"),
    4: (SAMPLE_SCHEMA_NAME, "jsonschema", "json"),
}

TOPICS: tuple[Topic, ...] = (
    Topic(1, "/camera", 1),
    Topic(2, "/tool/depth", 2),
    Topic(3, "/tool/mask", 2),
    Topic(4, "/tool/annotations", 3),
    Topic(5, "/parts/depth", 2),
    Topic(6, "/parts/mask", 2),
    Topic(7, "/parts/annotations", 3),
    Topic(8, "/sample", 4),
)
TOPIC_BY_NAME = {t.name: t for t in TOPICS}
TOPIC_BY_ID = {t.channel_id: t for t in TOPICS}
IMAGE_TOPICS = {
    "/tool/depth": "tool_depth",
    "/tool/mask": "tool_mask",
    "/parts/depth": "parts_depth",
    "/parts/mask": "parts_mask",
}

_num = {"type": "number"}
_vec3 = {"type": "array", "items": _num, "minItems": 3, "maxItems": 3}
_quat = {"type": "array", "items": _num, "minItems": 4, "maxItems": 4}
_uv = {"type": "array", "items": _num, "minItems": 2, "maxItems": 2}
_box = {"type": "array", "items": {"type": "integer"}, "minItems": 4, "maxItems": 4}
_pose = {
    "type": "object",
    "required": ["position", "orientation"],
    "properties": {"position": _vec3, "orientation": _quat},
}
_two = {"minItems": 2, "maxItems": 2}
_symmetry = {
    "description": "every rotation mapping the object onto itself, in its own frame",
    "type": "object",
    "required": ["center", "axis", "turns"],
    "properties": {
        "center": _vec3,
        "axis": {"oneOf": [{"type": "null"}, _vec3]},
        "turns": {"type": "array", "items": _quat},
    },
}
_range = {"type": "array", "items": _num, **_two}

SAMPLE_JSON_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": f"tcgen.Sample/v{SCHEMA_VERSION}",
    "title": SAMPLE_SCHEMA_NAME,
    "description": (
        "Labels of one tool-construction sample. Metres, radians; camera frame is OpenCV "
        "(x right, y down, z forward); quaternions (x, y, z, w) with w >= 0; pixels (u, v) "
        "with the origin at the top-left pixel's centre; boxes (x1, y1, x2, y2) "
        "inclusive-exclusive."
    ),
    "type": "object",
    "required": [
        "schema_version",
        "generator",
        "job_seed",
        "scene_index",
        "camera",
        "framing",
        "noise",
        "tool",
        "parts",
        "pairs",
    ],
    "properties": {
        "schema_version": {"const": SCHEMA_VERSION},
        "generator": {"type": "string"},
        "job_seed": {"type": "integer"},
        "scene_index": {"type": "integer", "minimum": 0},
        "camera": {
            "type": "object",
            "required": ["width", "height", "K", "pose_world"],
            "properties": {
                "width": {"type": "integer"},
                "height": {"type": "integer"},
                "K": {"type": "array", "items": _num, "minItems": 9, "maxItems": 9},
                "pose_world": _pose,
            },
        },
        "framing": {
            "type": "object",
            "required": ["camera_distance", "frame_slack", "near_depth", "max_tilt_deg", "scatter"],
            "properties": {
                "camera_distance": _range,
                "frame_slack": _range,
                "near_depth": _num,
                "max_tilt_deg": _num,
                "scatter": _num,
            },
        },
        "noise": {
            "type": "object",
            "required": ["model"],
            "properties": {"model": {"type": "string"}},
        },
        "tool": {
            "type": "object",
            "required": [
                "family",
                "source",
                "box",
                "mask_id",
                "pose",
                "visible_fraction",
                "attach_xyz",
                "attach_uv",
                "symmetry",
            ],
            "properties": {
                "family": {"type": "string"},
                "source": {"type": "string"},
                "box": _box,
                "mask_id": {"type": "integer"},
                "pose": _pose,
                "visible_fraction": _num,
                "attach_xyz": _vec3,
                "attach_uv": _uv,
                "symmetry": _symmetry,
            },
        },
        "parts": {
            "type": "array",
            "items": {
                "type": "object",
                "required": [
                    "index",
                    "family",
                    "source",
                    "box",
                    "mask_id",
                    "pose",
                    "visible_fraction",
                    "symmetry",
                ],
                "properties": {
                    "index": {"type": "integer"},
                    "family": {"type": "string"},
                    "source": {"type": "string"},
                    "box": _box,
                    "mask_id": {"type": "integer"},
                    "pose": _pose,
                    "visible_fraction": _num,
                    "symmetry": _symmetry,
                },
            },
        },
        "pairs": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["parts", "fitness", "target"],
                "properties": {
                    "parts": {"type": "array", "items": {"type": "integer"}, **_two},
                    "fitness": {"type": "number", "minimum": 0, "maximum": 1},
                    "target": {"type": "boolean"},
                    "attach_xyz": {
                        "oneOf": [{"type": "null"}, {"type": "array", "items": _vec3, **_two}]
                    },
                    "attach_uv": {
                        "oneOf": [{"type": "null"}, {"type": "array", "items": _uv, **_two}]
                    },
                    "quaternions": {
                        "oneOf": [{"type": "null"}, {"type": "array", "items": _quat, **_two}]
                    },
                },
            },
        },
    },
}


def schema_data(schema_id: int) -> bytes:
    """The bytes stored in the MCAP Schema record: a FileDescriptorSet or the JSON schema."""
    name, encoding, _ = SCHEMAS[schema_id]
    if encoding == "jsonschema":
        return json.dumps(SAMPLE_JSON_SCHEMA, separators=(",", ":")).encode()
    cls = {1: CameraCalibration, 2: RawImage, 3: ImageAnnotations}[schema_id]
    assert cls.DESCRIPTOR.full_name == name
    return build_file_descriptor_set(cls).SerializeToString()


def _stamp(scene_index: int) -> Timestamp:
    return Timestamp(seconds=scene_index // 1_000_000_000, nanos=scene_index % 1_000_000_000)


def _image(stamp: Timestamp, array: np.ndarray, encoding: str, dtype: str) -> bytes:
    h, w = array.shape
    data = np.ascontiguousarray(array, dtype=dtype).tobytes()
    return RawImage(
        timestamp=stamp,
        frame_id=FRAME_ID,
        width=w,
        height=h,
        encoding=encoding,
        step=w * np.dtype(dtype).itemsize,
        data=data,
    ).SerializeToString()


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> Color:
    return Color(r=r, g=g, b=b, a=a)


TOOL_COLOR = _rgba(0.2, 0.6, 1.0)
TARGET_COLOR = _rgba(0.1, 0.9, 0.3)
OTHER_COLOR = _rgba(0.7, 0.7, 0.7, 0.8)
ATTACH_COLOR = _rgba(1.0, 0.2, 0.2)
TEXT_BG = _rgba(0.0, 0.0, 0.0, 0.6)


def _box_loop(stamp: Timestamp, box: list[int], color: Color, thickness: float) -> PointsAnnotation:
    # Foxglove's image coordinates start at the top-left pixel's corner; boxes are
    # inclusive-exclusive pixel indices, so their corners are the box numbers themselves.
    x1, y1, x2, y2 = (float(v) for v in box)
    return PointsAnnotation(
        timestamp=stamp,
        type=PointsAnnotation.LINE_LOOP,
        points=[Point2(x=x1, y=y1), Point2(x=x2, y=y1), Point2(x=x2, y=y2), Point2(x=x1, y=y2)],
        outline_color=color,
        thickness=thickness,
    )


def _dot(stamp: Timestamp, uv: list[float], color: Color) -> CircleAnnotation:
    # (u, v) has its origin at the top-left pixel's centre: shift by half a pixel for Foxglove
    return CircleAnnotation(
        timestamp=stamp,
        position=Point2(x=float(uv[0]) + 0.5, y=float(uv[1]) + 0.5),
        diameter=8.0,
        thickness=2.0,
        fill_color=color,
        outline_color=_rgba(1, 1, 1),
    )


def _label(stamp: Timestamp, box: list[int], text: str, color: Color) -> TextAnnotation:
    return TextAnnotation(
        timestamp=stamp,
        position=Point2(x=float(box[0]), y=float(box[1])),
        text=text,
        font_size=12.0,
        text_color=color,
        background_color=TEXT_BG,
    )


def tool_annotations(sample: Sample, stamp: Timestamp) -> ImageAnnotations:
    """The tool's box, family and the point where its two parts meet."""
    t = sample.tool
    return ImageAnnotations(
        points=[_box_loop(stamp, t.box, TOOL_COLOR, 2.0)],
        circles=[_dot(stamp, t.attach_uv, ATTACH_COLOR)],
        texts=[_label(stamp, t.box, f"tool: {t.family}", TOOL_COLOR)],
    )


def parts_annotations(sample: Sample, stamp: Timestamp) -> ImageAnnotations:
    """Every candidate's box and index; the target pair in green with its attach points."""
    target = next((p for p in sample.pairs if p.target), None)
    chosen = set(target.parts) if target else set()
    ann = ImageAnnotations()
    for part in sample.parts:
        color = TARGET_COLOR if part.index in chosen else OTHER_COLOR
        ann.points.append(_box_loop(stamp, part.box, color, 2.0 if part.index in chosen else 1.0))
        ann.texts.append(
            _label(stamp, part.box, f"{part.index}: {part.family} ({part.source})", color)
        )
    if target is not None and target.attach_uv:
        for uv in target.attach_uv:
            ann.circles.append(_dot(stamp, uv, ATTACH_COLOR))
    return ann


def camera_calibration(sample: Sample, stamp: Timestamp) -> CameraCalibration:
    fx, _, cx, _, fy, cy, _, _, _ = (float(v) for v in sample.camera.K)
    return CameraCalibration(
        timestamp=stamp,
        frame_id=FRAME_ID,
        width=sample.camera.width,
        height=sample.camera.height,
        distortion_model="plumb_bob",
        D=[0.0] * 5,
        K=[float(v) for v in sample.camera.K],
        R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
        P=[fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0],
    )


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON: labels must be plain lists and numbers")


def labels_json(sample: Sample) -> bytes:
    """`Sample.labels()` as compact JSON, checked to read back equal so a reader gets the
    same labels the generator made (tuples, NaN or arrays in labels would not)."""
    labels = sample.labels()
    text = json.dumps(
        labels, separators=(",", ":"), ensure_ascii=False, allow_nan=False, default=_jsonable
    )
    back = json.loads(text)
    try:
        same = back == labels
    except ValueError:  # an array somewhere: its == is elementwise
        same = False
    if not same:
        raise ValueError(
            f"sample {sample.scene_index}: labels do not survive JSON unchanged "
            f"(first difference at {_first_difference(labels, back)}); use lists, ints, floats"
        )
    return text.encode()


def _first_difference(a: Any, b: Any, path: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in a:
            if k not in b or _differs(a[k], b[k]):
                return _first_difference(a[k], b.get(k), f"{path}.{k}")
    elif isinstance(a, list | tuple) and isinstance(b, list):
        if type(a) is tuple:
            return f"{path or '.'} (a tuple)"
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            if _differs(x, y):
                return _first_difference(x, y, f"{path}[{i}]")
    return f"{path or '.'} ({type(a).__name__} {a!r:.40})"


def _differs(a: Any, b: Any) -> bool:
    try:
        return bool(a != b) or type(a) is tuple
    except ValueError:
        return True


def encode_messages(sample: Sample) -> list[tuple[int, bytes]]:
    """(channel id, payload) for every topic of one sample, in topic order."""
    w, h = sample.camera.width, sample.camera.height
    for name in IMAGE_TOPICS.values():
        arr = getattr(sample, name)
        want = np.uint16 if name.endswith("depth") else np.uint8
        if arr.shape != (h, w) or arr.dtype != want:
            raise ValueError(
                f"sample {sample.scene_index}: {name} is {arr.dtype} {arr.shape}, "
                f"expected {np.dtype(want)} {(h, w)}"
            )
    stamp = _stamp(sample.scene_index)
    return [
        (1, camera_calibration(sample, stamp).SerializeToString()),
        (2, _image(stamp, sample.tool_depth, DEPTH_ENCODING, "<u2")),
        (3, _image(stamp, sample.tool_mask, MASK_ENCODING, "u1")),
        (4, tool_annotations(sample, stamp).SerializeToString()),
        (5, _image(stamp, sample.parts_depth, DEPTH_ENCODING, "<u2")),
        (6, _image(stamp, sample.parts_mask, MASK_ENCODING, "u1")),
        (7, parts_annotations(sample, stamp).SerializeToString()),
        (8, labels_json(sample)),
    ]


def decode_image(data: bytes, topic: str) -> np.ndarray:
    """A RawImage payload back to the (H, W) array the generator made."""
    msg = RawImage.FromString(data)
    depth = topic.endswith("depth")
    encoding, dtype = (DEPTH_ENCODING, np.uint16) if depth else (MASK_ENCODING, np.uint8)
    if msg.encoding != encoding:
        raise ValueError(f"{topic} has encoding {msg.encoding!r}, expected {encoding!r}")
    itemsize = np.dtype(dtype).itemsize
    if msg.step != msg.width * itemsize or len(msg.data) != msg.step * msg.height:
        raise ValueError(
            f"{topic}: {len(msg.data)} bytes do not make a {msg.width}x{msg.height} image"
        )
    arr = np.frombuffer(msg.data, dtype=np.dtype(dtype).newbyteorder("<"))
    return arr.reshape(msg.height, msg.width).astype(dtype)  # a writable, native-order copy
