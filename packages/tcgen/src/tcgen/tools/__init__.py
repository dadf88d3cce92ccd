"""The tool library: procedural families, model-combination tools and user meshes.

`FAMILIES` holds every procedural (source "procedural") and combination (source
"combination") family by name; `primitive_part(rng)` gives a T/L/X/I distractor part;
`load_mesh_library(dir)` loads user meshes (source "imported").
"""

from . import combination as _combination  # noqa: F401  (registers the combo_* families)
from . import families as _families  # noqa: F401  (registers the families)
from .base import FAMILIES, Builder, Family, Tool
from .combination import PRIMITIVES, primitive_part
from .imported import MeshLibrary, MeshSkippedWarning, load_mesh_library

__all__ = [
    "FAMILIES",
    "PRIMITIVES",
    "Builder",
    "Family",
    "MeshLibrary",
    "MeshSkippedWarning",
    "Tool",
    "load_mesh_library",
    "primitive_part",
]
