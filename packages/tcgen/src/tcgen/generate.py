"""One seed and index in, one complete labelled `Sample` out.

The stages run in the order of DESIGN.md: tool, cut and candidates with fitness, physics for
both scenes, one camera for both, rendering, noise, labels. Anything that would make a label
untrustworthy (an object off the table or out of view, a target part mostly hidden, no clear
target) redraws from the same random stream, so the result still depends only on
(config, job_seed, scene_index).
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.spatial.transform import Rotation

from .config import GeneratorConfig
from .construct import Table, centre_of_mass
from .framing import frame_scenes
from .geometry import apply, canonical_quat, invert, pose_of
from .library import tool_library
from .physics import Body, simulator
from .sample import PairLabel, PartLabel, Pose, Sample, ToolLabel
from .sensing import (
    Mesh,
    apply_noise,
    camera_from_config,
    intrinsics,
    make_renderer,
    to_millimetres,
)
from .sensing.noise import noise_parameters
from .sensing.render import background_meshes
from .symmetry import find_symmetry
from .table import draw_table
from .tools.base import to_arrays
from .version import __version__

MAX_ATTEMPTS = 50
TOOL_SPREAD = 0.04  # metres around the table centre where the tool is dropped
MIN_VISIBLE = 0.1  # every object: enough of it shows to have a box
MIN_TARGET_VISIBLE = 0.5  # the tool and the target pair's parts
GENERATOR = f"tcgen {__version__}"

Stages = dict[str, float]


class SampleError(RuntimeError):
    """No valid sample after MAX_ATTEMPTS redraws (a config that cannot work)."""


@contextmanager
def _timed(stages: Stages | None, name: str):
    start = time.perf_counter()
    yield
    if stages is not None:
        stages[name] += time.perf_counter() - start


@dataclass
class Scene:
    """A sample with the geometry it was made from, for checks and for simulated execution.

    Poses are world-from-object; each object's vertices are in its own frame (for candidate
    parts that fill a role, the origin is the attach point and the axes are the tool's).
    """

    sample: Sample
    table: Table
    camera_world: np.ndarray
    tool_world: np.ndarray
    parts_world: list[np.ndarray]


def generate_sample(
    config: GeneratorConfig, job_seed: int, scene_index: int, stages: Stages | None = None
) -> Sample:
    """The sample (job_seed, scene_index) of this config; `stages` accumulates seconds per stage."""
    return generate_scene(config, job_seed, scene_index, stages).sample


def generate_scene(
    config: GeneratorConfig, job_seed: int, scene_index: int, stages: Stages | None = None
) -> Scene:
    """Like `generate_sample`, keeping the meshes and world poses behind the labels."""
    rng = np.random.default_rng([job_seed, scene_index])
    library = tool_library(config.meshes)
    for _ in range(MAX_ATTEMPTS):
        with _timed(stages, "mesh"):
            tool = library.reference(rng)
        with _timed(stages, "cut_label"):
            n_parts = int(rng.integers(config.parts[0], config.parts[1] + 1))
            table = draw_table(
                rng,
                tool,
                n_parts,
                config.margin,
                config.min_fitness,
                library.other,
                library.primitive,
            )
        if table is None:
            continue
        scene = _stage(config, job_seed, scene_index, rng, table, stages)
        if scene is not None:
            return scene
    raise SampleError(
        f"no valid sample for seed {job_seed} index {scene_index} after {MAX_ATTEMPTS} draws"
    )


class _Object:
    """An object of a scene: its render mesh and collision body in its own frame."""

    def __init__(self, solid, pieces: list[np.ndarray]) -> None:
        self.vertices, self.faces = to_arrays(solid)
        self.body = Body(pieces, centre_of_mass(solid), float(solid.volume()))


def _stage(
    config: GeneratorConfig,
    job_seed: int,
    scene_index: int,
    rng: np.random.Generator,
    table: Table,
    stages: Stages | None,
) -> Scene | None:
    """Physics, camera, rendering, noise and labels for a drawn table; None to redraw."""
    tool_obj = _Object(table.tool.solid, table.tool.pieces)
    part_objs = [_Object(c.solid, c.pieces) for c in table.candidates]
    sim = simulator()
    with _timed(stages, "physics"):
        tool_poses = sim.settle([tool_obj.body], rng, TOOL_SPREAD)
        part_poses = sim.settle([o.body for o in part_objs], rng, config.scatter)
    if tool_poses is None or part_poses is None:
        return None

    K = intrinsics(config)
    width, height = config.size
    with _timed(stages, "render"):
        placed = [(tool_obj, tool_poses[0]), *zip(part_objs, part_poses, strict=True)]
        world_cam = frame_scenes(
            rng, config, K, np.concatenate([apply(T, o.vertices) for o, T in placed])
        )
        if world_cam is None:
            return None
        cam_world = invert(world_cam)
        renderer = make_renderer(config.renderer)
        tool_cam = cam_world @ tool_poses[0]
        parts_cam = [cam_world @ T for T in part_poses]
        tool_view = renderer.render(
            [*background_meshes(cam_world), _mesh(tool_obj, tool_cam, 1)], K, width, height
        )
        parts_view = renderer.render(
            [
                *background_meshes(cam_world),
                *(
                    _mesh(o, T, k + 1)
                    for k, (o, T) in enumerate(zip(part_objs, parts_cam, strict=True))
                ),
            ],
            K,
            width,
            height,
        )
    tool_visible = _visible_fractions(tool_view)
    parts_visible = _visible_fractions(parts_view)
    if tool_visible.get(1, 0) < MIN_TARGET_VISIBLE:
        return None
    if any(parts_visible.get(k + 1, 0) < MIN_VISIBLE for k in range(len(part_objs))):
        return None
    if any(parts_visible[k + 1] < MIN_TARGET_VISIBLE for k in table.target):
        return None

    with _timed(stages, "noise"):
        noise = noise_parameters(config.noise, width)
        tool_depth = to_millimetres(apply_noise(tool_view.depth, noise, rng))
        parts_depth = to_millimetres(apply_noise(parts_view.depth, noise, rng))

    with _timed(stages, "symmetry"):
        tool_symmetry = find_symmetry(table.tool.solid, config.symmetry_iou)
        part_symmetries = [find_symmetry(c.solid, config.symmetry_iou) for c in table.candidates]

    camera = camera_from_config(config, world_cam)
    joint = table.joints[table.construction_of(*table.target)]
    attach_tool = apply(tool_cam, joint[None])[0]
    tool_label = ToolLabel(
        family=table.tool.family,
        source=table.tool.source,
        box=_box(tool_view.mask, 1),
        mask_id=1,
        pose=_pose(tool_cam),
        visible_fraction=tool_visible[1],
        attach_xyz=_floats(attach_tool),
        attach_uv=_floats(camera.project(attach_tool)[0]),
        symmetry=tool_symmetry,
    )
    parts = [
        PartLabel(
            index=k,
            family=c.family,
            source=c.source,
            box=_box(parts_view.mask, k + 1),
            mask_id=k + 1,
            pose=_pose(T),
            visible_fraction=parts_visible[k + 1],
            symmetry=symmetry,
        )
        for k, (c, T, symmetry) in enumerate(
            zip(table.candidates, parts_cam, part_symmetries, strict=True)
        )
    ]
    pairs = [
        _pair_label(table, i, j, tool_cam, parts_cam, camera)
        for i, j in combinations(range(len(part_objs)), 2)
    ]
    sample = Sample(
        job_seed=job_seed,
        scene_index=scene_index,
        camera=camera,
        noise=noise,
        tool=tool_label,
        parts=parts,
        pairs=pairs,
        tool_depth=tool_depth,
        tool_mask=tool_view.mask,
        parts_depth=parts_depth,
        parts_mask=parts_view.mask,
        generator=GENERATOR,
        framing=config.framing(),
    )
    return Scene(sample, table, world_cam, tool_poses[0], part_poses)


def _pair_label(table: Table, i: int, j: int, tool_cam, parts_cam, camera) -> PairLabel:
    fitness = table.fitness[(i, j)]
    target = (i, j) == table.target
    if fitness <= 0:
        return PairLabel([i, j], 0.0, target)
    # each part's origin is its attach point, and its axes are the tool's: the rotation that
    # puts it in the reference tool's pose is R_tool * R_part^-1, all in the camera frame
    attach = np.stack([parts_cam[k][:3, 3] for k in (i, j)])
    quats = [canonical_quat(_quat(tool_cam[:3, :3] @ parts_cam[k][:3, :3].T)) for k in (i, j)]
    return PairLabel(
        [i, j],
        fitness,
        target,
        attach_xyz=[_floats(a) for a in attach],
        attach_uv=[_floats(uv) for uv in camera.project(attach)],
        quaternions=[_floats(q) for q in quats],
    )


def _quat(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_quat()


def _mesh(obj: _Object, cam_obj: np.ndarray, mask_id: int) -> Mesh:
    return Mesh(apply(cam_obj, obj.vertices), obj.faces, mask_id)


def _visible_fractions(view) -> dict[int, float]:
    return {
        k: float(np.count_nonzero(view.mask == k) / n) if n else 0.0
        for k, n in view.solo_pixels.items()
    }


def _box(mask: np.ndarray, mask_id: int) -> list[int]:
    """(x1, y1, x2, y2), inclusive-exclusive, of an instance's visible pixels."""
    instance = mask == mask_id
    rows = np.flatnonzero(instance.any(axis=1))
    cols = np.flatnonzero(instance.any(axis=0))
    return [int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1]


def _pose(T: np.ndarray) -> Pose:
    position, orientation = pose_of(T)
    return Pose(_floats(position), _floats(orientation))


def _floats(a) -> list[float]:
    return [float(x) for x in np.asarray(a).ravel()]


def stage_timer() -> Stages:
    """A fresh per-stage accumulator for `generate_sample(..., stages=...)`."""
    return defaultdict(float)


__all__ = ["SampleError", "Scene", "generate_sample", "generate_scene", "stage_timer"]
