"""The tool library: procedural families, model-combination tools and user meshes."""

from . import families as _families  # noqa: F401  (registers the families)
from .base import FAMILIES, Builder, Family, Tool

__all__ = ["FAMILIES", "Builder", "Family", "Tool"]
