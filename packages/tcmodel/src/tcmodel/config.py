"""Model configuration: the four variants of the paper's Table I and the size presets.

A `ModelConfig` is everything needed to rebuild a model's modules; checkpoints store it as a
plain dict, so a checkpoint can be loaded without knowing how it was trained.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

# variant -> (relation module, RoI kind); "none" means the heads read the pair feature directly
VARIANTS: dict[str, tuple[str, str]] = {
    "tc-rcnn-or": ("none", "original"),
    "tc-rcnn-sr": ("none", "square"),
    "tc-grcnn-or": ("ggnn", "original"),
    "tc-grcnn-sr": ("ggnn", "square"),
}
# how Table I spells each variant, for the markdown report
PAPER_NAMES = {
    "tc-rcnn-or": "TC-RCNN(OR)",
    "tc-rcnn-sr": "TC-RCNN(SR)",
    "tc-grcnn-or": "TC-GRCNN(OR)",
    "tc-grcnn-sr": "TC-GRCNN(SR)",
}
# where rotations and attach points come from (docs/model.md): a CNN on top-down height maps in
# the table frame, a CNN on image-plane depth crops, or the paper's linear heads
GEOMETRIES = ("table", "crop", "heads")
# `tcmodel refit`'s recipe: on 10,000 training samples the terms choose 2 points better on
# validation than on 5,000, their best epochs 19 to 30 (docs/model.md, "More samples for the refit")
REFIT_SAMPLES = 10_000
REFIT_EPOCHS = 35
TRUNK_INPUTS = ("table", "median")
REFERENCE_WIDTH = 640  # the paper's SR sides and anchor sizes are given at 640x480
FPN_LEVELS = 3  # the trunk's layer1..3
# tcgen's tool families (`tcgen.tools.FAMILIES`, sorted) and its standalone distractor parts'
# (`PRIMITIVES`), which the pairs' family term tells apart; written out so that a checkpoint's
# config keeps the list it was trained with
FAMILY_NAMES = (
    "awl", "axe", "brush", "chisel", "combo_L", "combo_T", "combo_X", "file", "hammer", "hoe",
    "knife", "ladle", "mallet", "pickaxe", "rake", "saw", "scraper", "screwdriver", "spatula",
    "spoon", "squeegee", "trowel", "wrench",
    "primitive_I", "primitive_L", "primitive_T", "primitive_X",
)  # fmt: skip


class ConfigError(ValueError):
    """A variant, preset or option the model cannot be built with."""


@dataclass(frozen=True)
class ModelConfig:
    """Sizes and switches of one TC-GRCNN model; pixels are at the model's input resolution."""

    variant: str = "tc-grcnn-sr"
    preset: str = "small"
    input_size: tuple[int, int] = (320, 240)  # (width, height) the depth maps are resized to
    backbone: str = "mini"  # "mini" (width-reduced ResNet of BasicBlocks) or "resnet101"
    widths: tuple[int, int, int, int] = (16, 32, 64, 128)  # mini only: planes of layer1..4
    blocks: tuple[int, int, int, int] = (1, 1, 1, 1)  # mini only: blocks of layer1..4
    stem_width: int = 16  # mini only
    layer3_stride: int = 2  # 1 kept single-level tiny models at stride 8
    norm: str = "group"  # "group" (batch-size independent, trains from scratch) or "batch"
    # SR RoI sides at 640 px width, scaled with the input width (the paper: 200 parts, 300 tool)
    sr_part: float = 200.0
    sr_tool: float = 300.0
    # "metres": SR squares of sr_part_m / sr_tool_m at the object's depth (the paper's 200 and
    # 300 px at 640 for a Kinect at about 0.7 m); "pixels": the paper's squares, sr_part/sr_tool
    sr_units: str = "metres"
    sr_part_m: float = 0.25
    sr_tool_m: float = 0.38
    roi_size: int = 7
    # "fpn": a FeaturePyramidNetwork on layer1..3 (strides 4, 8, 16) for the RPN and the box
    # stage; "single": layer3 alone (checkpoints from before the FPN)
    features: str = "fpn"
    fpn_channels: int = 64
    # RPN: anchor sizes at 640 px width (scaled like the SR sides), one per FPN level (or all on
    # the single level), fitted to the framed data's boxes (docs/model.md); wide ratios for long
    # thin parts
    anchor_sizes: tuple[float, ...] = (60.0, 120.0, 240.0)
    aspect_ratios: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0)
    rpn_pre_nms: tuple[int, int] = (1000, 500)  # (training, testing)
    rpn_post_nms: tuple[int, int] = (200, 100)
    rpn_batch_per_image: int = 256
    rpn_nms: float = 0.7
    # anchors between the two IoUs are ignored; a narrow band teaches the RPN that half a part
    # is not a part (the box stage after it learns the rest)
    rpn_fg_iou: float = 0.6
    rpn_bg_iou: float = 0.5
    # "split": the tool images and the parts images have their own RPN and box-stage heads
    # (model/detection.py says why); "shared": one set for both (checkpoints from before)
    detector_heads: str = "split"
    # the box stage after the RPN (Faster R-CNN's RoI head, class-agnostic)
    box_hidden: int = 256
    # RoIAlign samples per bin side: 1 for the FPN, where each box is pooled from the level at
    # which it is 5-6 cells across and a 7x7 bin is under a cell (the backward pass of the
    # box stage's RoIAlign was a quarter of a tiny training step at 2); 2 before it
    box_sampling: int = 1
    box_batch_per_image: int = 128
    # detections that become candidate parts at evaluation
    det_score: float = 0.5
    det_nms: float = 0.4
    det_contained: float = 0.7  # drop a detection whose area lies this much inside a better one
    max_parts: int = 8
    # pair branch
    hidden: int = 128  # GGNN hidden size
    ggnn_steps: int = 5  # T in equations (2)-(3)
    aggregate: str = "sum"  # "sum" as equation (2), or "mean" over the other nodes
    box_jitter: float = 0.1  # std of GT box jitter while training, as a fraction of the box size
    hard_negatives: int = 2  # false detections added to each training sample's candidates
    depth_scale: float = 0.05  # metres of height above the table that map to 1.0 at the input
    # where rotations and attach points come from: "crop" (model/geometry.py, a CNN on a depth
    # crop of each object) or "heads" (linear heads on the pair feature, the paper's)
    geometry: str = "table"
    geometry_part: float = 240.0  # crop sides at 640 px width, scaled like the SR sides
    geometry_tool: float = 360.0
    table_part: float = 0.32  # metres: sides of the table-frame branch's top-down crops
    table_tool: float = 0.5
    table_width: int = 32  # channels of the table-frame branch's first convolutions
    # cells a side of the second look's crops, the one that tells the face and the end: 48 is
    # 6.7 mm a cell for a part, 96 is 3.3 mm, nearer the input's 2-3 mm pixels (48 x 2^k)
    table_cells: int = 48
    # the same for the tool's second look (0: table_cells): 48 is 10.4 mm a cell of its 0.5 m
    table_tool_cells: int = 0
    # the part's attach point: "mlp", regressed from the second look's flattened 6x6 vector, or
    # "heatmap", the expectation of a heatmap over its 24x24 cells (model/attach_maps.py)
    table_attach: str = "mlp"
    # metres a side of a third look at the part, centred where the second put its attach point
    # and turned onto its heading, that regresses the point again from a close-up (0: none)
    table_refine: float = 0.1
    # a third look at the whole part turned onto the second's heading with its end, that reads
    # the face down again, given the end
    table_face: bool = False
    # a pair's fitness also read from the table-frame branch's shape vectors (model/shape_pairs.py)
    pair_shape: bool = True
    # and from each object's sizes in metres along and across its heading (model/sizes.py):
    # on for new models since a whole-model run measured it (docs/model.md)
    pair_size: bool = True
    # and from whether each part is of the tool's family, each object's family learned from the
    # labels' (model/families.py): on for new models since whole-model runs measured it
    # (docs/model.md, "The pairs' family term")
    pair_family: bool = True
    # and each part's width, height and slant at both ends of its length, the end nearer its
    # attach point first (model/sizes.py, `end_sizes`): two parts of one cut meet at one cross-
    # section; off, as refits on 20,000 and 40,000 samples gained nothing (docs/model.md)
    pair_ends: bool = False
    families: tuple[str, ...] = FAMILY_NAMES
    # what the trunk (and so the detector) reads: "table", each pixel's height above the table
    # plane fitted to the image, holes filled on that plane; or "median", the height above the
    # image's median depth, holes at it (checkpoints before): under a tilted camera that is a ramp
    # of up to +-12 cm across the table, several times a thin part's height (docs/model.md)
    trunk_input: str = "table"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ConfigError(f"unknown variant {self.variant!r}; one of {', '.join(VARIANTS)}")
        if self.backbone not in ("mini", "resnet101"):
            raise ConfigError(f"unknown backbone {self.backbone!r}; one of mini, resnet101")
        if self.norm not in ("group", "batch"):
            raise ConfigError(f"unknown norm {self.norm!r}; one of group, batch")
        if self.aggregate not in ("sum", "mean"):
            raise ConfigError(f"unknown aggregate {self.aggregate!r}; one of sum, mean")
        if self.geometry not in GEOMETRIES:
            raise ConfigError(f"unknown geometry {self.geometry!r}; one of {', '.join(GEOMETRIES)}")
        if self.trunk_input not in TRUNK_INPUTS:
            raise ConfigError(
                f"unknown trunk_input {self.trunk_input!r}; one of {', '.join(TRUNK_INPUTS)}"
            )
        for name in ("pair_shape", "pair_size", "pair_family", "pair_ends"):
            if getattr(self, name) and self.geometry != "table":
                raise ConfigError(
                    f"{name} reads the table-frame branch: it needs geometry 'table', not "
                    f"{self.geometry!r} (set {name} false)"
                )
        if self.pair_ends and not (self.pair_size or self.pair_family):
            raise ConfigError(
                "pair_ends adds to the sizes that pair_size and pair_family read: "
                "it needs one of them"
            )
        for name in ("table_cells", "table_tool_cells"):
            cells = getattr(self, name)
            if name == "table_tool_cells" and cells == 0:  # the parts' cells
                continue
            multiple = cells // 48
            if cells % 48 or multiple < 1 or multiple & (multiple - 1):
                raise ConfigError(f"{name} must be 48 times a power of two, not {cells}")
        if self.table_attach not in ("mlp", "heatmap"):
            raise ConfigError(f"unknown table_attach {self.table_attach!r}; one of mlp, heatmap")
        if not 0.0 <= self.table_refine < self.table_part:
            raise ConfigError(
                f"table_refine must be 0 (off) or a side in metres under table_part "
                f"({self.table_part}), not {self.table_refine}"
            )
        if self.sr_units not in ("metres", "pixels"):
            raise ConfigError(f"unknown sr_units {self.sr_units!r}; one of metres, pixels")
        if self.features not in ("fpn", "single"):
            raise ConfigError(f"unknown features {self.features!r}; one of fpn, single")
        if self.detector_heads not in ("split", "shared"):
            raise ConfigError(
                f"unknown detector_heads {self.detector_heads!r}; one of split, shared"
            )
        if self.features == "fpn" and len(self.anchor_sizes) != FPN_LEVELS:
            raise ConfigError(
                f"features 'fpn' needs one anchor size per level ({FPN_LEVELS}); "
                f"got {len(self.anchor_sizes)}: {list(self.anchor_sizes)}"
            )
        if self.max_parts < 2:
            raise ConfigError("max_parts must be at least 2: a pair needs two parts")

    @property
    def holes_on_table(self) -> bool:
        """Whether a depth map's holes are filled on its fitted table (the trunk reads heights
        above that table, where a hole at the median depth would be a bump or a pit)."""
        return self.trunk_input == "table"

    @property
    def relation(self) -> str:
        return VARIANTS[self.variant][0]

    @property
    def rois(self) -> str:
        return VARIANTS[self.variant][1]

    @property
    def scale(self) -> float:
        """Input width over the paper's 640: pixel sizes given at 640 px are multiplied by it."""
        return self.input_size[0] / REFERENCE_WIDTH

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"unknown model config keys: {', '.join(unknown)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        kw.setdefault("geometry", "heads")  # checkpoints written before the geometry branch
        kw.setdefault("features", "single")  # and before the FPN
        kw.setdefault("detector_heads", "shared")  # and before the tool's own heads
        kw.setdefault("box_sampling", 2)
        kw.setdefault("sr_units", "pixels")  # and before metric squares
        kw.setdefault("pair_shape", False)  # and before the pairs' shape term
        kw.setdefault("pair_size", False)  # and before the size term
        kw.setdefault("pair_family", False)  # and before the family term
        kw.setdefault("table_refine", 0.0)  # and before the attach close-up
        kw.setdefault("trunk_input", "median")  # and before the trunk read the table's heights
        return cls(**kw)


PRESETS: dict[str, dict[str, Any]] = {
    # The paper's model: ResNet-101 trunk at 640x480, SR RoIs 200/300 px.
    "paper": {
        "input_size": (640, 480),
        "backbone": "resnet101",
        "hidden": 1024,
        "fpn_channels": 256,  # torchvision's resnet_fpn_backbone
        "box_hidden": 1024,
        "box_batch_per_image": 256,
        "rpn_pre_nms": (2000, 1000),
        "rpn_post_nms": (300, 100),
    },
    # Sized for a 2-core CPU: one training step (batch 2) well under a second.
    "small": {
        "input_size": (256, 192),
        "backbone": "mini",
        "stem_width": 16,
        "widths": (16, 32, 64, 128),
        "blocks": (1, 1, 1, 1),
        "hidden": 128,
        "rpn_pre_nms": (600, 300),
        "rpn_post_nms": (100, 50),
        "rpn_batch_per_image": 128,
    },
    # For tests: overfits a handful of samples in about a minute on a CPU.
    "tiny": {
        "input_size": (128, 96),
        "backbone": "mini",
        "stem_width": 16,
        "widths": (16, 24, 48, 64),
        "blocks": (1, 1, 1, 1),
        "fpn_channels": 48,
        "hidden": 64,
        "box_hidden": 128,
        "box_batch_per_image": 64,
        "rpn_pre_nms": (300, 200),
        "rpn_post_nms": (120, 60),  # 60 / 40 missed a part of the 16 generated samples in three
        "rpn_batch_per_image": 256,
        "rpn_fg_iou": 0.5,  # small boxes on a coarse grid: few anchors reach 0.6
        "rpn_bg_iou": 0.4,
        # no attach close-up: at 128x96 a pixel is 6 to 8 mm on the table, so the close-up's
        # 2 mm cells would see no more than the second look's 6.7 mm
        "table_refine": 0.0,
        # half the table-frame CNNs' width: a quarter of their cost, and still enough for 16
        # samples (the generated-sample overfit test: 80-84 s instead of 91-95, docs/model.md)
        "table_width": 16,
    },
}


def model_config(
    variant: str = "tc-grcnn-sr", preset: str = "small", **overrides: Any
) -> ModelConfig:
    """The config of `variant` at `preset`, with any field overridden by keyword."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; one of {', '.join(PRESETS)}")
    return ModelConfig(variant=variant, preset=preset, **{**PRESETS[preset], **overrides})
