"""Procedural tool families, each built from convex primitives along +x in realistic sizes.

Every family samples its dimensions (metres) from ranges typical of the real tool, with the
overall length between 10 and 45 cm, and builds itself with `Builder`. The handle runs along the
x axis through the origin, so a cut plane through the x axis always meets the tool.
"""

from __future__ import annotations

import numpy as np

from .base import Builder, Tool, family

# Primitives always overlap by this much: two that merely touch union into two bodies.
OVERLAP = 0.002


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
        .cylinder(sr, sl + OVERLAP, center=(hl + (sl - OVERLAP) / 2, 0, 0), axis="x")
        .cylinder(
            sr, tip, center=(hl + sl + tip / 2 - OVERLAP, 0, 0), axis="x", radius_end=sr * 0.3
        )
        .build("screwdriver", p)
    )


# --- point sets for hulls -------------------------------------------------------------------


def _rect(x: float, y0: float, y1: float, z0: float, z1: float) -> np.ndarray:
    """The four corners of an axis-aligned rectangle in the plane x = const."""
    return np.array([[x, y0, z0], [x, y1, z0], [x, y0, z1], [x, y1, z1]], dtype=np.float64)


def _ring(x: float, radius: float, n: int = 12, cy: float = 0.0, cz: float = 0.0) -> np.ndarray:
    """Points of a circle in the plane x = const, to hull a round handle end into a neck."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([np.full(n, x), cy + radius * np.cos(a), cz + radius * np.sin(a)])


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


# --- striking and chopping tools --------------------------------------------------------------


def _mallet_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.20, 0.28),
        "handle_radius": _u(rng, 0.011, 0.015),
        "head_radius": _u(rng, 0.025, 0.04),
        "head_length": _u(rng, 0.08, 0.13),
    }


@family("mallet", _mallet_params)
def mallet(p: dict[str, float]) -> Tool:
    """A round handle ending inside a fat cylindrical head that lies across it (along y)."""
    L, r, R, hl = p["handle_length"], p["handle_radius"], p["head_radius"], p["head_length"]
    return (
        Builder()
        .cylinder(r, L, center=(L / 2, 0, 0), axis="x")
        .cylinder(R, hl, center=(L - r + R, 0, 0), axis="y", segments=32)
        .build("mallet", p)
    )


def _axe_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.28, 0.34),
        "handle_radius": _u(rng, 0.012, 0.016),
        "head_height": _u(rng, 0.05, 0.07),
        "head_thickness": _u(rng, 0.018, 0.026),
        "blade_reach": _u(rng, 0.075, 0.10),
        "edge_length": _u(rng, 0.07, 0.10),
        "poll_length": _u(rng, 0.02, 0.03),
    }


@family("axe", _axe_params)
def axe(p: dict[str, float]) -> Tool:
    """A hatchet: handle, a box eye with a poll behind it, and a wedge blade flaring to +y."""
    L, r = p["handle_length"], p["handle_radius"]
    hh, ht, reach, el = p["head_height"], p["head_thickness"], p["blade_reach"], p["edge_length"]
    eye = r + 0.006
    xh = L - hh / 2
    blade = np.vstack(
        [
            _rect(xh - hh / 2, eye - OVERLAP, eye - OVERLAP, -ht / 2, ht / 2),
            _rect(xh + hh / 2, eye - OVERLAP, eye - OVERLAP, -ht / 2, ht / 2),
            _rect(xh - el / 2, reach, reach, -0.0008, 0.0008),
            _rect(xh + el / 2, reach, reach, -0.0008, 0.0008),
        ]
    )
    poll = p["poll_length"]
    return (
        Builder()
        .cylinder(r, L, center=(L / 2, 0, 0), axis="x")
        .box((hh, poll + eye, ht), center=(xh, (eye - poll) / 2, 0))
        .hull_of(blade)
        .build("axe", p)
    )


def _pickaxe_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.27, 0.34),
        "handle_radius": _u(rng, 0.013, 0.017),
        "head_span": _u(rng, 0.08, 0.12),
        "head_radius": _u(rng, 0.011, 0.016),
        "tip_sweep": _u(rng, 0.005, 0.02),
        "eye_length": _u(rng, 0.035, 0.05),
    }


@family("pickaxe", _pickaxe_params)
def pickaxe(p: dict[str, float]) -> Tool:
    """A handle through an eye block, with a pointed pick and a flat adze sweeping back."""
    L, r, span = p["handle_length"], p["handle_radius"], p["head_span"]
    hr, sweep, el = p["head_radius"], p["tip_sweep"], p["eye_length"]
    xe = L - el / 2 + 0.004
    a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    root = np.column_stack([xe + hr * np.cos(a), np.zeros(12), hr * np.sin(a)])
    pick = np.vstack([root, [[xe - sweep, -span, 0.0], [xe - sweep + 0.003, -span, 0.0]]])
    adze = np.vstack([root, _rect(xe - sweep, span, span, -0.011, 0.011)])
    adze[-4:, 0] += np.array([-0.002, -0.002, 0.002, 0.002])
    return (
        Builder()
        .cylinder(r, L, center=(L / 2, 0, 0), axis="x")
        .box((el, 2 * r + 0.012, 2 * r + 0.008), center=(xe, 0, 0))
        .hull_of(pick)
        .hull_of(adze)
        .build("pickaxe", p)
    )


# --- kitchen tools ----------------------------------------------------------------------------


def _spatula_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.12, 0.17),
        "handle_radius": _u(rng, 0.008, 0.012),
        "neck_length": _u(rng, 0.03, 0.05),
        "neck_drop": _u(rng, 0.004, 0.02),
        "blade_length": _u(rng, 0.07, 0.11),
        "blade_width": _u(rng, 0.06, 0.09),
        "blade_thickness": _u(rng, 0.0015, 0.003),
    }


@family("spatula", _spatula_params)
def spatula(p: dict[str, float]) -> Tool:
    """A turner: round handle, a neck bending down, and a wide thin blade."""
    hl, r, nl, drop = p["handle_length"], p["handle_radius"], p["neck_length"], p["neck_drop"]
    bl, bw, t = p["blade_length"], p["blade_width"], p["blade_thickness"]
    x0 = hl + nl
    neck = np.vstack(
        [_ring(hl - r, 0.7 * r), _rect(x0 + 0.004, -bw / 4, bw / 4, -drop - t / 2, -drop + t / 2)]
    )
    return (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .hull_of(neck)
        .box((bl, bw, t), center=(x0 + bl / 2, 0, -drop))
        .build("spatula", p)
    )


def _spoon_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.09, 0.14),
        "handle_width": _u(rng, 0.010, 0.015),
        "handle_thickness": _u(rng, 0.0025, 0.004),
        "bowl_length": _u(rng, 0.022, 0.035),
        "bowl_width": _u(rng, 0.014, 0.022),
        "bowl_depth": _u(rng, 0.005, 0.009),
    }


@family("spoon", _spoon_params)
def spoon(p: dict[str, float]) -> Tool:
    """A flat handle widening to its end, and a bowl: a squashed (solid, convex) ellipsoid."""
    hl, w, t = p["handle_length"], p["handle_width"], p["handle_thickness"]
    a, b, c = p["bowl_length"], p["bowl_width"], p["bowl_depth"]
    handle = np.vstack(
        [_rect(0, -0.7 * w, 0.7 * w, -t / 2, t / 2), _rect(hl, -w / 3, w / 3, -t / 2, t / 2)]
    )
    return (
        Builder()
        .hull_of(handle)
        .ellipsoid((a, b, c), center=(hl + 0.9 * a, 0, 0))
        .build("spoon", p)
    )


def _ladle_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.18, 0.26),
        "handle_radius": _u(rng, 0.004, 0.007),
        "bowl_radius": _u(rng, 0.03, 0.045),
        "bowl_height": _u(rng, 0.02, 0.032),
        "neck_drop": _u(rng, 0.008, 0.018),
    }


@family("ladle", _ladle_params)
def ladle(p: dict[str, float]) -> Tool:
    """A long thin handle, a short neck dropping to a deep round bowl below the handle's line."""
    hl, r, R, h, drop = (
        p["handle_length"],
        p["handle_radius"],
        p["bowl_radius"],
        p["bowl_height"],
        p["neck_drop"],
    )
    cx = hl + 0.95 * R
    return (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .rod((hl - 0.01, 0, 0), (hl + 0.4 * R, 0, -drop), 1.2 * r)
        .ellipsoid((R, R, h), center=(cx, 0, -drop), segments=24)
        .build("ladle", p)
    )


# --- garden tools -----------------------------------------------------------------------------


def _rake_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.22, 0.30),
        "handle_radius": _u(rng, 0.012, 0.016),
        "head_width": _u(rng, 0.08, 0.14),
        "bar_size": _u(rng, 0.010, 0.014),
        "tine_length": _u(rng, 0.04, 0.07),
        "tine_width": _u(rng, 0.004, 0.007),
        "tines": float(rng.integers(4, 8)),
    }


@family("rake", _rake_params)
def rake(p: dict[str, float]) -> Tool:
    """A hand rake: handle, a bar across its end (y) and a row of tines pointing down (-z)."""
    hl, r, hw, bs = p["handle_length"], p["handle_radius"], p["head_width"], p["bar_size"]
    tl, tw, n = p["tine_length"], p["tine_width"], max(3, round(p["tines"]))
    xb = hl + bs / 2 - 0.003
    b = (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .box((bs, hw, bs), center=(xb, 0, 0))
    )
    for y in np.linspace(-(hw - tw) / 2, (hw - tw) / 2, n):
        b.box((tw, tw, tl), center=(xb, y, -tl / 2))
    return b.build("rake", p)


def _hoe_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.22, 0.30),
        "handle_radius": _u(rng, 0.012, 0.016),
        "neck_length": _u(rng, 0.03, 0.05),
        "blade_width": _u(rng, 0.06, 0.10),
        "blade_height": _u(rng, 0.04, 0.06),
        "blade_thickness": _u(rng, 0.003, 0.005),
    }


@family("hoe", _hoe_params)
def hoe(p: dict[str, float]) -> Tool:
    """A hand hoe: handle, a neck going down from its end, a flat blade square to the handle."""
    hl, r, nl = p["handle_length"], p["handle_radius"], p["neck_length"]
    bw, bh, bt = p["blade_width"], p["blade_height"], p["blade_thickness"]
    xb = hl + 0.012
    return (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .rod((hl - 0.01, 0, 0), (xb, 0, -nl), 0.006)
        .box((bt, bw, bh), center=(xb, 0, -nl - bh / 2 + 0.006))
        .build("hoe", p)
    )


def _trowel_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.10, 0.13),
        "handle_radius": _u(rng, 0.012, 0.016),
        "neck_length": _u(rng, 0.02, 0.035),
        "neck_drop": _u(rng, 0.005, 0.02),
        "blade_length": _u(rng, 0.10, 0.15),
        "blade_width": _u(rng, 0.05, 0.08),
        "blade_thickness": _u(rng, 0.002, 0.003),
    }


@family("trowel", _trowel_params)
def trowel(p: dict[str, float]) -> Tool:
    """A garden trowel: round handle, a neck stepping down, a flat pointed blade."""
    hl, r, nl, drop = p["handle_length"], p["handle_radius"], p["neck_length"], p["neck_drop"]
    bl, bw, t = p["blade_length"], p["blade_width"], p["blade_thickness"]
    x0 = hl + nl - 0.005
    z0, z1 = -drop - t / 2, -drop + t / 2
    blade = np.vstack(
        [
            _rect(x0, -bw / 3, bw / 3, z0, z1),
            _rect(x0 + 0.35 * bl, -bw / 2, bw / 2, z0, z1),
            _rect(x0 + bl, -0.002, 0.002, z0, z1),
        ]
    )
    return (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .rod((hl - 0.01, 0, 0), (hl + nl, 0, -drop), 0.005)
        .hull_of(blade)
        .build("trowel", p)
    )


# --- workshop tools ---------------------------------------------------------------------------


def _wrench_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.10, 0.20),
        "handle_width": _u(rng, 0.014, 0.022),
        "handle_thickness": _u(rng, 0.005, 0.008),
        "jaw_opening": _u(rng, 0.008, 0.019),
        "jaw_length": _u(rng, 0.012, 0.02),
        "jaw_width": _u(rng, 0.007, 0.011),
    }


@family("wrench", _wrench_params)
def wrench(p: dict[str, float]) -> Tool:
    """An open-end spanner: a flat bar with a round end, flaring into a U-shaped jaw head."""
    hl, hw, ht = p["handle_length"], p["handle_width"], p["handle_thickness"]
    op, jl, jw = p["jaw_opening"], p["jaw_length"], p["jaw_width"]
    span, hb, jt = op + 2 * jw, 0.5 * op + 0.006, 1.15 * ht
    flare = np.vstack(
        [
            _rect(hl - 0.02, -hw / 2, hw / 2, -ht / 2, ht / 2),
            _rect(hl, -span / 2, span / 2, -jt / 2, jt / 2),
        ]
    )
    b = (
        Builder()
        .box((hl, hw, ht), center=(hl / 2, 0, 0))
        .cylinder(hw / 2, ht, center=(0, 0, 0), axis="z")
        .hull_of(flare)
        .box((hb, span, jt), center=(hl + hb / 2 - 0.001, 0, 0))
    )
    for side in (-1, 1):
        b.box((jl + 0.002, jw, jt), center=(hl + hb + jl / 2 - 0.002, side * (op + jw) / 2, 0))
    return b.build("wrench", p)


def _knife_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.09, 0.13),
        "handle_height": _u(rng, 0.018, 0.026),
        "handle_thickness": _u(rng, 0.012, 0.018),
        "blade_length": _u(rng, 0.08, 0.20),
        "blade_height": _u(rng, 0.018, 0.04),
        "blade_thickness": _u(rng, 0.0015, 0.0025),
    }


@family("knife", _knife_params)
def knife(p: dict[str, float]) -> Tool:
    """A box handle and a blade (flat in x-y): thick spine at +y, sharp edge below, curved tip."""
    hl, hh, ht = p["handle_length"], p["handle_height"], p["handle_thickness"]
    bl, bh, t = p["blade_length"], p["blade_height"], p["blade_thickness"]
    s, e = hh / 2 - 0.002, 0.00025
    x0 = hl - 0.005
    blade = np.vstack(
        [
            _rect(x0, s, s, -t / 2, t / 2),
            _rect(x0, s - bh, s - bh, -e, e),
            _rect(x0 + 0.7 * bl, s, s, -0.35 * t, 0.35 * t),
            _rect(x0 + 0.7 * bl, s - 0.75 * bh, s - 0.75 * bh, -e, e),
            _rect(hl + bl, s - 0.002, s - 0.002, -e, e),
        ]
    )
    return Builder().box((hl, hh, ht), center=(hl / 2, 0, 0)).hull_of(blade).build("knife", p)


def _brush_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.10, 0.16),
        "handle_radius": _u(rng, 0.007, 0.011),
        "ferrule_length": _u(rng, 0.02, 0.03),
        "head_width": _u(rng, 0.025, 0.06),
        "head_thickness": _u(rng, 0.008, 0.015),
        "bristle_length": _u(rng, 0.04, 0.06),
    }


@family("brush", _brush_params)
def brush(p: dict[str, float]) -> Tool:
    """A paint brush: round handle, a neck widening into a flat ferrule, tapering bristles."""
    hl, r, fl = p["handle_length"], p["handle_radius"], p["ferrule_length"]
    w, t, bl = p["head_width"], p["head_thickness"], p["bristle_length"]
    x0 = hl + 0.01
    neck = np.vstack([_ring(hl - 0.01, r), _rect(x0, -w / 2, w / 2, -t / 2, t / 2)])
    x1 = x0 + fl
    bristles = np.vstack(
        [
            _rect(x1 - 0.002, -0.48 * w, 0.48 * w, -0.45 * t, 0.45 * t),
            _rect(x1 + bl, -w / 2, w / 2, -0.15 * t, 0.15 * t),
        ]
    )
    return (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .hull_of(neck)
        .box((fl + OVERLAP, w, t), center=(x0 + (fl - OVERLAP) / 2, 0, 0))
        .hull_of(bristles)
        .build("brush", p)
    )


def _scraper_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.09, 0.12),
        "handle_radius": _u(rng, 0.011, 0.015),
        "ferrule_length": _u(rng, 0.01, 0.02),
        "blade_length": _u(rng, 0.04, 0.07),
        "blade_base_width": _u(rng, 0.025, 0.035),
        "blade_edge_width": _u(rng, 0.04, 0.08),
        "blade_thickness": _u(rng, 0.001, 0.002),
    }


@family("scraper", _scraper_params)
def scraper(p: dict[str, float]) -> Tool:
    """A putty knife: round handle, a tapering ferrule, a thin blade flaring to a wide edge."""
    hl, r, fl = p["handle_length"], p["handle_radius"], p["ferrule_length"]
    bl, b0, b1, t = (
        p["blade_length"],
        p["blade_base_width"],
        p["blade_edge_width"],
        p["blade_thickness"],
    )
    x0 = hl + fl - 0.006
    blade = np.vstack(
        [_rect(x0, -b0 / 2, b0 / 2, -t, t), _rect(x0 + bl, -b1 / 2, b1 / 2, -t / 2, t / 2)]
    )
    return (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .cylinder(r, fl, center=(hl + fl / 2 - OVERLAP, 0, 0), axis="x", radius_end=0.6 * r)
        .hull_of(blade)
        .build("scraper", p)
    )


def _squeegee_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.20, 0.30),
        "handle_radius": _u(rng, 0.010, 0.014),
        "holder_width": _u(rng, 0.12, 0.25),
        "holder_depth": _u(rng, 0.015, 0.025),
        "holder_height": _u(rng, 0.015, 0.025),
        "blade_length": _u(rng, 0.008, 0.015),
        "blade_thickness": _u(rng, 0.003, 0.005),
    }


@family("squeegee", _squeegee_params)
def squeegee(p: dict[str, float]) -> Tool:
    """A window squeegee: handle, a holder bar across its end, a rubber strip sticking out."""
    hl, r, hw = p["handle_length"], p["handle_radius"], p["holder_width"]
    hd, hh, bl, bt = p["holder_depth"], p["holder_height"], p["blade_length"], p["blade_thickness"]
    xh = hl + hd / 2 - 0.004
    return (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .box((hd, hw, hh), center=(xh, 0, 0))
        .box((bl + 0.004, 0.98 * hw, bt), center=(xh + hd / 2 + bl / 2 - 0.002, 0, 0))
        .build("squeegee", p)
    )


def _chisel_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.09, 0.13),
        "handle_radius": _u(rng, 0.012, 0.016),
        "shank_length": _u(rng, 0.06, 0.12),
        "blade_width": _u(rng, 0.006, 0.025),
        "blade_thickness": _u(rng, 0.004, 0.007),
        "bevel_length": _u(rng, 0.015, 0.025),
    }


@family("chisel", _chisel_params)
def chisel(p: dict[str, float]) -> Tool:
    """A wood chisel: round handle, a ferrule cone, a flat shank and a bevelled edge."""
    hl, r, sl = p["handle_length"], p["handle_radius"], p["shank_length"]
    bw, bt, bev = p["blade_width"], p["blade_thickness"], p["bevel_length"]
    x0 = hl + 0.01
    x1 = x0 + sl
    bevel = np.vstack(
        [
            _rect(x1 - 0.001, -bw / 2, bw / 2, -bt / 2, bt / 2),
            _rect(x1 + bev, -bw / 2, bw / 2, -bt / 2, -bt / 2 + 0.0005),
        ]
    )
    return (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .cylinder(r, 0.015, center=(hl + 0.0075 - OVERLAP, 0, 0), axis="x", radius_end=0.55 * r)
        .box((sl + 0.004, bw, bt), center=(x0 + sl / 2 - 0.002, 0, 0))
        .hull_of(bevel)
        .build("chisel", p)
    )


def _file_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.08, 0.11),
        "handle_radius": _u(rng, 0.010, 0.014),
        "blade_length": _u(rng, 0.10, 0.20),
        "blade_width": _u(rng, 0.012, 0.022),
        "blade_thickness": _u(rng, 0.003, 0.006),
    }


@family("file", _file_params)
def file(p: dict[str, float]) -> Tool:
    """A flat file: round handle, a ferrule, a long flat blade tapering to the point."""
    hl, r, bl, bw, bt = (
        p["handle_length"],
        p["handle_radius"],
        p["blade_length"],
        p["blade_width"],
        p["blade_thickness"],
    )
    x0 = hl + 0.008
    blade = np.vstack(
        [
            _rect(x0 - 0.004, -bw / 2, bw / 2, -bt / 2, bt / 2),
            _rect(x0 + 0.7 * bl, -bw / 2, bw / 2, -bt / 2, bt / 2),
            _rect(x0 + bl, -0.3 * bw, 0.3 * bw, -0.3 * bt, 0.3 * bt),
        ]
    )
    return (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .cylinder(r, 0.012, center=(hl + 0.006 - OVERLAP, 0, 0), axis="x", radius_end=0.6 * r)
        .hull_of(blade)
        .build("file", p)
    )


def _saw_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.10, 0.13),
        "handle_height": _u(rng, 0.025, 0.032),
        "handle_thickness": _u(rng, 0.018, 0.024),
        "blade_length": _u(rng, 0.12, 0.24),
        "blade_height": _u(rng, 0.025, 0.04),
        "blade_thickness": _u(rng, 0.0008, 0.0012),
    }


@family("saw", _saw_params)
def saw(p: dict[str, float]) -> Tool:
    """A keyhole (pull) saw: a box handle and a thin blade narrowing to its tip."""
    hl, hh, ht = p["handle_length"], p["handle_height"], p["handle_thickness"]
    bl, bh, t = p["blade_length"], p["blade_height"], p["blade_thickness"]
    x0 = hl - 0.01
    top = bh / 2
    blade = np.vstack(
        [
            _rect(x0, top - bh, top, -t / 2, t / 2),
            _rect(hl + bl, top - 0.3 * bh, top, -t / 2, t / 2),
        ]
    )
    return Builder().box((hl, hh, ht), center=(hl / 2, 0, 0)).hull_of(blade).build("saw", p)


def _awl_params(rng: np.random.Generator) -> dict[str, float]:
    return {
        "handle_length": _u(rng, 0.07, 0.10),
        "handle_radius": _u(rng, 0.011, 0.016),
        "shaft_length": _u(rng, 0.04, 0.10),
        "shaft_radius": _u(rng, 0.0015, 0.0025),
    }


@family("awl", _awl_params)
def awl(p: dict[str, float]) -> Tool:
    """A handle, a ferrule cone, a thin shaft and a long point: a solid of revolution about x."""
    hl, r, sl, sr = p["handle_length"], p["handle_radius"], p["shaft_length"], p["shaft_radius"]
    tip = 0.012
    return (
        Builder()
        .cylinder(r, hl, center=(hl / 2, 0, 0), axis="x")
        .cylinder(r, 0.01, center=(hl + 0.005 - OVERLAP, 0, 0), axis="x", radius_end=0.4 * r)
        .cylinder(sr, sl, center=(hl + 0.006 + sl / 2, 0, 0), axis="x")
        .cylinder(
            sr,
            tip,
            center=(hl + 0.006 + sl + tip / 2 - OVERLAP, 0, 0),
            axis="x",
            radius_end=0.1 * sr,
        )
        .build("awl", p)
    )
