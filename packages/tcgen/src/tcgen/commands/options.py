"""The generator options shared by every command that makes samples (shard, preview, serve)."""

from __future__ import annotations

import argparse

from ..config import GeneratorConfig, parse_parts, parse_resolution


def add_generator_options(p: argparse.ArgumentParser) -> None:
    """--parts, --camera, --resolution, --noise, --meshes, --renderer, as DESIGN.md names them."""
    g = p.add_argument_group("generator")
    g.add_argument("--parts", default="3-6", help="candidate parts per sample (default 3-6)")
    g.add_argument(
        "--camera", default="kinect_v1", help="kinect_v1 (default), kinect_v2, realsense"
    )
    g.add_argument("--resolution", default=None, help="WIDTHxHEIGHT (default: the camera's)")
    g.add_argument("--noise", default="kinect", help="none, gaussian or kinect (default)")
    g.add_argument("--meshes", default=None, help="folder of your own tool meshes")
    g.add_argument("--renderer", default="egl", help="egl (default) or pybullet")


def config_from_args(args: argparse.Namespace) -> GeneratorConfig:
    """The GeneratorConfig the options describe; raises ConfigError naming the option."""
    return GeneratorConfig(
        parts=parse_parts(args.parts),
        camera=args.camera,
        resolution=parse_resolution(args.resolution) if args.resolution else None,
        noise=args.noise,
        meshes=args.meshes,
        renderer=args.renderer,
    )
