"""Procedural tool families, each built from convex primitives along +x in realistic sizes.

Every family samples its dimensions (metres) from ranges typical of the real tool, with the
overall length between 10 and 45 cm, and builds itself with `Builder`. The handle runs along the
x axis through the origin, so a cut plane through the x axis always meets the tool.
"""

from __future__ import annotations

import numpy as np

from .base import X_AXIS, Builder, Tool, family


def _hammer_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": rng.uniform(0.22, 0.34),
        "handle_radius": rng.uniform(0.011, 0.017),
        "head_length": rng.uniform(0.08, 0.13),
        "head_width": rng.uniform(0.022, 0.032),
    }


@family("hammer", _hammer_params)
def hammer(p: dict[str, float]) -> Tool:
    """A round handle with a box head across its end."""
    L, r, hl, hw = p["handle_length"], p["handle_radius"], p["head_length"], p["head_width"]
    return (
        Builder()
        .cylinder(r, L, center=(L / 2, 0, 0), axis="x")
        .box((hw, hl, hw), center=(L + hw / 2 - r * 0.5, 0, 0))
        .build("hammer", p)
    )


def _screwdriver_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": rng.uniform(0.08, 0.13),
        "handle_radius": rng.uniform(0.012, 0.018),
        "shaft_length": rng.uniform(0.06, 0.2),
        "shaft_radius": rng.uniform(0.0025, 0.004),
    }


@family("screwdriver", _screwdriver_params)
def screwdriver(p: dict[str, float]) -> Tool:
    """A fat handle, a thin coaxial shaft and a conical tip: a solid of revolution about x."""
    hl, hr, sl, sr = p["handle_length"], p["handle_radius"], p["shaft_length"], p["shaft_radius"]
    tip = 3 * sr
    return (
        Builder()
        .cylinder(hr, hl, center=(hl / 2, 0, 0), axis="x")
        .cylinder(sr, sl, center=(hl + sl / 2, 0, 0), axis="x")
        .cylinder(sr, tip, center=(hl + sl + tip / 2, 0, 0), axis="x", radius_end=sr * 0.3)
        .build("screwdriver", p, symmetry_axis=X_AXIS)
    )
