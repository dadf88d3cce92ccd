"""The generator options shared by every command that makes samples (shard, preview, serve)."""

from __future__ import annotations

import argparse

from ..config import GeneratorConfig, parse_parts, parse_resolution


def add_generator_options(p: argparse.ArgumentParser) -> None:
    """--parts, --camera, --resolution, --noise, --meshes, --renderer, as DESIGN.md names them,
    and the framing and symmetry settings of schema 2 (docs/architecture.md)."""
    g = p.add_argument_group("generator")
    g.add_argument("--parts", default="3-6", help="candidate parts per sample (default 3-6)")
    g.add_argument(
        "--camera", default="kinect_v1", help="kinect_v1 (default), kinect_v2, realsense"
    )
    g.add_argument("--resolution", default=None, help="WIDTHxHEIGHT (default: the camera's)")
    g.add_argument("--noise", default="kinect", help="none, gaussian or kinect (default)")
    g.add_argument("--meshes", default=None, help="folder of your own tool meshes")
    g.add_argument("--renderer", default="egl", help="egl (default) or pybullet")
    d = GeneratorConfig()
    g.add_argument(
        "--max-distance",
        type=float,
        default=d.max_distance,
        help=f"farthest the camera stands from the table, metres (default {d.max_distance})",
    )
    g.add_argument(
        "--frame-slack",
        type=float,
        default=d.frame_slack,
        help="the camera stands 1 to this many times the closest distance that keeps every "
        f"object in view (default {d.frame_slack})",
    )
    g.add_argument(
        "--scatter",
        type=float,
        default=d.scatter,
        help=f"metres around the table centre the parts are dropped (default {d.scatter})",
    )
    g.add_argument(
        "--symmetry-iou",
        type=float,
        default=d.symmetry_iou,
        help=f"self-IoU at which a turn is a symmetry (default {d.symmetry_iou})",
    )


def config_from_args(args: argparse.Namespace) -> GeneratorConfig:
    """The GeneratorConfig the options describe; raises ConfigError naming the option."""
    return GeneratorConfig(
        parts=parse_parts(args.parts),
        camera=args.camera,
        resolution=parse_resolution(args.resolution) if args.resolution else None,
        noise=args.noise,
        meshes=args.meshes,
        renderer=args.renderer,
        max_distance=args.max_distance,
        frame_slack=args.frame_slack,
        scatter=args.scatter,
        symmetry_iou=args.symmetry_iou,
    )
