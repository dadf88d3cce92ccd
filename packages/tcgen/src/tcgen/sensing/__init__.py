"""The depth camera: where it is, what it renders, and how its noise looks."""

from .camera import camera_from_config, intrinsics, look_at, random_view
from .noise import apply_noise, to_millimetres
from .render import Mesh, make_renderer

__all__ = [
    "Mesh",
    "apply_noise",
    "camera_from_config",
    "intrinsics",
    "look_at",
    "make_renderer",
    "random_view",
    "to_millimetres",
]
