"""Where reference tools and distractors come from: the procedural families and user meshes."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from .tools import FAMILIES, Tool
from .tools.combination import primitive_part
from .tools.imported import MeshLibrary, load_mesh_library

P_IMPORTED = 0.5  # with --meshes, half the reference tools are the user's


class ToolLibrary:
    """Draws tools for one generator config; user meshes are loaded once per process."""

    def __init__(self, meshes: str | None = None) -> None:
        self.families = [FAMILIES[name] for name in sorted(FAMILIES)]
        self.meshes: MeshLibrary | None = load_mesh_library(Path(meshes)) if meshes else None
        if self.meshes is not None and not len(self.meshes):
            raise ValueError(f"--meshes {meshes}: no usable mesh in the folder")

    def reference(self, rng: np.random.Generator) -> Tool:
        """A reference tool: a user mesh (if given, half the time) or a procedural family."""
        if self.meshes is not None and rng.random() < P_IMPORTED:
            return self.meshes.make(rng)
        return self.families[int(rng.integers(len(self.families)))].make(rng)

    def other(self, rng: np.random.Generator) -> Tool:
        """A tool whose parts serve as distractors."""
        return self.reference(rng)

    @staticmethod
    def primitive(rng: np.random.Generator) -> Tool:
        """A cylinder-based T, L, X or I part."""
        return primitive_part(rng)


@lru_cache(maxsize=4)
def tool_library(meshes: str | None) -> ToolLibrary:
    return ToolLibrary(meshes)
