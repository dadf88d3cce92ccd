"""TC-GRCNN (the paper's Fig. 3) and its ablations, composed of named, swappable stages; this
module only wires them together."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..config import ModelConfig
from .boxes import build_box_head
from .detection import box_targets, propose_and_detect
from .detector import Detector
from .families import FamilyPairs
from .geometry import GeometryBranch, assemble
from .ggnn import build_relation
from .heads import Heads
from .losses import Criterion
from .output import TCOutput
from .pairs import PairFeatures, enumerate_pairs, pair_rows, segment_log_softmax
from .pyramid import Pyramid
from .rois import RoIs
from .rpn import build_rpn
from .shape_pairs import ShapePairs
from .sizes import END_DIM, SIZE_DIM
from .table import Scene, Views, pixels_per_metre, scenes
from .table_geometry import TableGeometry
from .targets import false_parts, jitter_boxes, with_false_parts
from .transform import above_table
from .trunk import Trunk

# the geometry branch's losses (crop-side units, chordal distance) weighted to the order of the
# fitness loss
GEOMETRY_WEIGHTS = {"attach": 4.0, "quaternion": 1.0}
GEOMETRY_BRANCHES: dict[str, type[nn.Module]] = {"table": TableGeometry, "crop": GeometryBranch}
SHAPE_DIM = 256  # the table-frame branch's hidden vector per object
SIZE_HIDDEN = 256  # the size term's width (docs/model.md, "The pairs' size term")


def size_and_family_terms(cfg: ModelConfig) -> tuple[ShapePairs | None, FamilyPairs | None]:
    """New (untrained) modules of the pairs' size and family terms, where `cfg` has them: the
    model's own, and what `tcmodel refit` fits again."""
    sizes = SIZE_DIM + (END_DIM if cfg.pair_ends else 0)
    size = ShapePairs(sizes, SIZE_HIDDEN) if cfg.pair_size else None
    family = FamilyPairs(SHAPE_DIM, sizes, len(cfg.families)) if cfg.pair_family else None
    return size, family


class TCGRCNN(nn.Module):
    """Tool depth + parts depth -> boxes, ranked pairs, attach points and rotations.

    The stages are the paper's Fig. 3, each a module: `trunk`, `pyramid` (the FPN), `rpn`,
    `box_head` (Faster R-CNN's box stage), `detector`, `rois`, `pair_features`, `relation`
    (GGNN, or none for TC-RCNN) and `heads`; `criterion` computes the pair branch's losses. The
    four variants differ only in `rois` (square or original) and `relation`. The `geometry`
    branch (the table frame's, or the image plane's `crop`) gives the rotations and attach points
    where there is one, else the heads do; with `cfg.pair_shape` the table-frame branch's shape
    vectors add `pair_shape`'s term to every pair's fitness logit, its sizes `pair_size`'s,
    and with `cfg.pair_family` whether each part is of the tool's family `pair_family`'s.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.trunk = Trunk(cfg)
        self.pyramid = Pyramid(cfg, self.trunk)
        channels = self.pyramid.out_channels
        self.rpn = build_rpn(cfg, channels)
        self.box_head = build_box_head(cfg, channels, self.pyramid.strides)
        # with split heads `rpn` and `box_head` are the parts images' (see detection.py)
        split = cfg.detector_heads == "split"
        self.tool_rpn = build_rpn(cfg, channels) if split else None
        self.tool_box_head = build_box_head(cfg, channels, self.pyramid.strides) if split else None
        self.detector = Detector(cfg)
        self.rois = RoIs(cfg, self.pyramid.pair_stride)
        self.pair_features = PairFeatures(cfg, channels)
        self.relation = build_relation(cfg, self.pair_features.out_features)
        self.heads = Heads(self.relation.out_features, geometry=cfg.geometry == "heads")
        self.geometry = GEOMETRY_BRANCHES[cfg.geometry](cfg) if cfg.geometry != "heads" else None
        self.pair_shape = ShapePairs(SHAPE_DIM) if cfg.pair_shape else None
        self.pair_size, self.pair_family = size_and_family_terms(cfg)
        self.criterion = Criterion(**GEOMETRY_WEIGHTS) if self.geometry else Criterion()

    @property
    def detection_heads(self) -> list[tuple[nn.Module, nn.Module]]:
        """[(rpn, box stage)] for both images, or the tool images' then the parts images'."""
        if self.tool_rpn is None or self.tool_box_head is None:
            return [(self.rpn, self.box_head)]
        return [(self.tool_rpn, self.tool_box_head), (self.rpn, self.box_head)]

    @torch.no_grad()
    def add_false_detections(
        self,
        proposals: list[Tensor],
        objectness: list[Tensor],
        targets: list[dict[str, Tensor]],
        size: tuple[int, int],
    ) -> list[dict[str, Tensor]]:
        """Targets with up to `hard_negatives` false positives of the detector (run on the RPN's
        proposals) added as parts."""
        _, _, part_boxes, part_scores = self.detector(proposals, objectness, size)
        out = []
        for t, boxes, scores in zip(targets, part_boxes, part_scores, strict=True):
            room = min(self.cfg.max_parts - len(t["part_boxes"]), self.cfg.hard_negatives)
            out.append(with_false_parts(t, false_parts(t, boxes, scores, self.cfg.det_score, room)))
        return out

    def forward(
        self,
        tool: Tensor,
        parts: Tensor,
        targets: list[dict[str, Tensor]] | None = None,
        boxes: tuple[list[Tensor], list[Tensor]] | None = None,
        views: Views | None = None,
    ) -> TCOutput:
        """tool, parts: (B, 1, h, w) prepared depth. With targets, the pair branch reads the
        ground-truth boxes (jittered while training) and the losses are filled in. With `boxes`
        instead, (tool (1, 4), parts (n, 4)) per sample in input pixels, the pair branch reads
        those and no box is detected (geometry judged apart from detection: --gt-boxes). `views`
        (the camera at the input size, each image's table depth) are what the table-frame
        geometry branch, the metric RoIs and a trunk that reads heights above the table need to
        work in metres."""
        if targets is not None and boxes is not None:
            raise ValueError("give targets (training) or boxes (--gt-boxes), not both")
        levels, seen = self.levels(tool, parts, views, pair_only=boxes is not None)
        features = levels[self.pyramid.pair_level]
        if boxes is not None:
            return self.pair_branch(
                tool, parts, features, list(boxes[0]), list(boxes[1]), None, None, views, seen
            )
        tool_boxes, tool_scores, part_boxes, part_scores, targets, losses = self.detect(
            tool, parts, levels, targets
        )
        result = self.pair_branch(
            tool, parts, features, tool_boxes, part_boxes, tool_scores, part_scores, views, seen
        )
        if targets is not None:
            result.losses = {**losses, **self.criterion(result, targets)}
        return result

    def levels(
        self, tool: Tensor, parts: Tensor, views: Views | None, pair_only: bool = False
    ) -> tuple[dict[str, Tensor], tuple[Scene, Scene] | None]:
        """The trunk's and pyramid's levels of the B tool images then the B parts images (only
        the pair branch's and the coarser with `pair_only`), and the images' scenes where the
        trunk's input (heights above the table) needed them."""
        if self.cfg.trunk_input != "table":
            return self.pyramid(self.trunk(torch.cat([tool, parts])), pair_only), None
        if views is None:
            raise ValueError("a trunk that reads heights above the table needs the camera (views)")
        seen = scenes(tool, parts, views, self.cfg.depth_scale)
        heights = torch.cat(
            [
                above_table(seen[0], tool, self.cfg.depth_scale),
                above_table(seen[1], parts, self.cfg.depth_scale),
            ]
        )
        return self.pyramid(self.trunk(heights), pair_only), seen

    def detect(
        self,
        tool: Tensor,
        parts: Tensor,
        levels: dict[str, Tensor],
        targets: list[dict[str, Tensor]] | None,
    ) -> tuple[
        list[Tensor],
        list[Tensor] | None,
        list[Tensor],
        list[Tensor] | None,
        list[dict[str, Tensor]] | None,
        dict[str, Tensor],
    ]:
        """RPN and box stage -> (tool boxes, their scores, part boxes, their scores, the targets
        with any false detections added, the detection losses); with targets the boxes are the
        ground truth's, jittered while training, and carry no scores."""
        size = (int(tool.shape[-1]), int(tool.shape[-2]))
        wanted = None
        if targets is not None:
            wanted = box_targets(
                [t["tool_box"] for t in targets] + [t["part_boxes"] for t in targets]
            )
        proposals, objectness, detections, losses = propose_and_detect(
            self.detection_heads, torch.cat([tool, parts]), levels, wanted, self.training
        )

        if targets is None:
            tool_boxes, tool_scores, part_boxes, part_scores = self.detector(
                [d["boxes"] for d in detections], [d["scores"] for d in detections], size
            )
            return tool_boxes, tool_scores, part_boxes, part_scores, None, losses
        sigma = self.cfg.box_jitter if self.training else 0.0
        if self.training and self.cfg.hard_negatives > 0:
            targets = self.add_false_detections(proposals, objectness, targets, size)
        tool_boxes = [jitter_boxes(t["tool_box"], sigma, size) for t in targets]
        part_boxes = [jitter_boxes(t["part_boxes"], sigma, size) for t in targets]
        return tool_boxes, None, part_boxes, None, targets, losses

    def pair_branch(
        self,
        tool: Tensor,
        parts: Tensor,
        features: Tensor,
        tool_boxes: list[Tensor],
        part_boxes: list[Tensor],
        tool_scores: list[Tensor] | None,
        part_scores: list[Tensor] | None,
        views: Views | None = None,
        seen: tuple[Scene, Scene] | None = None,
    ) -> TCOutput:
        """RoIs, pair features, relation and heads on the given boxes (features: the pyramid's
        pair level, the B tool images then the B parts images), and the geometry branch on the
        images; `seen`, the images' scenes where the trunk's input needed them already."""
        b = len(tool_boxes)
        device = features.device
        tool_scale = part_scale = None
        if self.rois.square and self.rois.metric:
            if views is None:
                raise ValueError("metric square RoIs need the camera (views)")
            if seen is None:
                seen = scenes(tool, parts, views, self.cfg.depth_scale)
            tool_scale = pixels_per_metre(seen[0], views.tool_K, tool_boxes)
            part_scale = pixels_per_metre(seen[1], views.parts_K, part_boxes)
        tool_pooled, _ = self.rois(features[:b], tool_boxes, "tool", tool_scale)
        part_pooled, part_rois = self.rois(features[b:], part_boxes, "part", part_scale)
        counts = [len(p) for p in part_boxes]
        pairs, owner = enumerate_pairs(counts, device=device)
        phi = self.pair_features(part_pooled, tool_pooled, counts, pairs, owner)
        out = self.heads(self.relation(phi, owner))
        logits = out.logits
        objects = None
        if isinstance(self.geometry, TableGeometry):
            objects = self.geometry(tool, parts, tool_boxes, part_boxes, views, seen)
        elif self.geometry is not None:
            objects = self.geometry(tool, parts, tool_boxes, part_boxes)
        # the pairs' shape and size terms read the table-frame branch's per-object vectors
        for term, name in ((self.pair_shape, "embedding"), (self.pair_size, "sizes")):
            if term is not None:
                assert objects is not None
                part_poses, tool_poses = objects.part_poses, objects.tool_poses
                assert part_poses is not None and tool_poses is not None
                part_v, tool_v = getattr(part_poses, name), getattr(tool_poses, name)
                assert part_v is not None and tool_v is not None
                logits = logits + term(part_v, tool_v, pairs, owner, counts)
        part_families = tool_families = None
        if self.pair_family is not None:
            assert objects is not None and objects.part_poses is not None
            parts_seen, tool_seen = objects.part_poses, objects.tool_poses
            assert tool_seen is not None and parts_seen.sizes is not None
            assert tool_seen.sizes is not None
            term, part_families, tool_families = self.pair_family(
                parts_seen.embedding,
                parts_seen.sizes,
                tool_seen.embedding,
                tool_seen.sizes,
                pairs,
                owner,
                counts,
            )
            logits = logits + term
        attach_xyz = None
        if objects is not None:
            attach_uv, scale, quaternions, attach_xyz = assemble(objects, pairs, owner, counts)
        else:
            assert out.attach is not None and out.quaternions is not None
            # attach points are regressed in units of each part's RoI, about its box centre
            index = pair_rows(pairs, owner, counts)
            boxes = torch.cat(part_boxes)[index]
            centre = (boxes[..., :2] + boxes[..., 2:]) / 2
            scale = (part_rois[index][..., 2:] - part_rois[index][..., :2]).clamp(min=1.0)
            attach_uv, quaternions = centre + out.attach * scale, out.quaternions
        return TCOutput(
            tool_boxes=tool_boxes,
            part_boxes=part_boxes,
            tool_scores=tool_scores,
            part_scores=part_scores,
            pairs=pairs,
            owner=owner,
            logits=logits,
            scores=segment_log_softmax(logits, owner).exp(),
            attach_uv=attach_uv,
            attach_scale=scale,
            quaternions=quaternions,
            attach_xyz=attach_xyz,
            objects=objects,
            part_families=part_families,
            tool_families=tool_families,
        )
