"""The paper's "model combination" tools: cylinder-based T-, L-, X- and I-shaped parts.

TC-GRCNN builds part of its data from simple cylindrical models combined into T-, L- and
X-shaped parts, then joins two such parts into a tool. Because a part is a few cylinders with
explicit dimensions, "a similar part" is just the same shape with perturbed dimensions
(`Family.similar`), which is what makes near-miss candidates possible.

Every part lies along +x from x = 0 with its stem on the x axis:

- I: the stem alone (a plain cylinder, symmetric about x);
- T: a bar across the stem's far end, centred on it (along y);
- L: a bar at the stem's far end, sticking out to one side (+y) only;
- X: a bar crossing the stem part-way along it, at an angle to it (a "+" at 90 degrees).

A combination tool is a handle (an I, or an L with its bar at the near end as a grip) joined
end to end along x with a head (T, L or X): families `combo_T`, `combo_L`, `combo_X`, source
"combination". `primitive_part(rng)` gives a standalone part, source "distractor", for the
table's distractors.
"""

from __future__ import annotations

import numpy as np

from .base import Builder, Family, Tool, family

SHAPES = ("I", "T", "L", "X")
OVERLAP = 0.003  # parts overlap at a joint: cylinders that merely touch union into two bodies
P_GRIP = 0.3  # share of combination tools whose handle is an L (a grip bar at x = 0)


def add_part(
    b: Builder,
    shape: str,
    x0: float,
    stem_length: float,
    stem_radius: float,
    bar_length: float = 0.0,
    bar_radius: float = 0.0,
    bar_at: float = 1.0,
    bar_angle: float = np.pi / 2,
    reverse: bool = False,
) -> Builder:
    """Add the cylinders of one part whose stem runs along x from x0 to x0 + stem_length.

    `bar_at` (X only) is where the bar crosses the stem, as a fraction of the stem from x0;
    `bar_angle` (X only) is the bar's angle to the x axis in the x-y plane. `reverse` puts a T's
    or L's bar at the near end (x0) instead of the far end: how an L serves as a handle grip.
    """
    b.cylinder(stem_radius, stem_length, center=(x0 + stem_length / 2, 0, 0), axis="x")
    if shape == "I":
        return b
    if shape in ("T", "L"):
        # the bar's outer side is flush with the stem's end, so the stem sets the part's length
        xb = x0 + bar_radius if reverse else x0 + stem_length - bar_radius
        if shape == "T":
            return b.cylinder(bar_radius, bar_length, center=(xb, 0, 0), axis="y")
        y0 = -stem_radius  # start inside the stem, so the two cylinders overlap
        return b.cylinder(
            bar_radius, bar_length - y0, center=(xb, (bar_length + y0) / 2, 0), axis="y"
        )
    if shape == "X":
        c = np.array([x0 + bar_at * stem_length, 0.0, 0.0])
        d = np.array([np.cos(bar_angle), np.sin(bar_angle), 0.0]) * bar_length / 2
        return b.rod(c - d, c + d, bar_radius)
    raise ValueError(f"unknown part shape {shape!r}; one of {', '.join(SHAPES)}")


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _bar_params(rng: np.random.Generator, shape: str, prefix: str) -> dict[str, float]:
    """Dimensions of a T, L or X bar; the X also gets where and at what angle it crosses."""
    p = {
        f"{prefix}bar_length": _u(rng, 0.05, 0.12),
        f"{prefix}bar_radius": _u(rng, 0.007, 0.014),
    }
    if shape == "X":
        p[f"{prefix}bar_at"] = _u(rng, 0.45, 0.7)
        p[f"{prefix}bar_angle"] = _u(rng, np.pi / 4, np.pi / 2)
    return p


def _bar(p: dict[str, float], shape: str, prefix: str) -> dict[str, float]:
    keys = ("bar_length", "bar_radius") + (("bar_at", "bar_angle") if shape == "X" else ())
    return {k: p[prefix + k] for k in keys}


# --- combination tools ------------------------------------------------------------------------


def _combo_sampler(head: str):
    def sample(rng: np.random.Generator) -> dict[str, float]:
        p = {
            "handle_length": _u(rng, 0.10, 0.22),
            "handle_radius": _u(rng, 0.010, 0.016),
            # 0 means an I handle; params stay plain floats so `similar` can scale them
            "grip_length": _u(rng, 0.04, 0.07) if rng.random() < P_GRIP else 0.0,
            "grip_radius": _u(rng, 0.009, 0.013),
            "head_length": _u(rng, 0.05, 0.12),
            "head_radius": _u(rng, 0.008, 0.014),
        }
        p.update(_bar_params(rng, head, "head_"))
        return p

    return sample


def _combo_builder(head: str):
    name = f"combo_{head}"

    def build(p: dict[str, float]) -> Tool:
        b = Builder()
        hl = p["handle_length"]
        if p["grip_length"] > 0:
            add_part(
                b,
                "L",
                0.0,
                hl,
                p["handle_radius"],
                p["grip_length"],
                p["grip_radius"],
                reverse=True,
            )
        else:
            add_part(b, "I", 0.0, hl, p["handle_radius"])
        bar = _bar(p, head, "head_")
        add_part(b, head, hl - OVERLAP, p["head_length"] + OVERLAP, p["head_radius"], **bar)
        tool = b.build(name, p, source="combination")
        tool.joint_x = hl - OVERLAP / 2  # inside the overlap, so the cut face is one disc
        return tool

    build.__name__ = build.__qualname__ = name
    build.__doc__ = f"A handle (I, or L with a grip bar at x = 0) joined end to end with a {head}."
    return build


for _head in ("T", "L", "X"):
    family(f"combo_{_head}", _combo_sampler(_head), source="combination")(_combo_builder(_head))


# --- standalone parts (distractors) -----------------------------------------------------------


def _primitive_sampler(shape: str):
    def sample(rng: np.random.Generator) -> dict[str, float]:
        # stems within 0.07-0.215 m keep `similar` (+-15%) inside the 0.06-0.25 m part range
        p = {"stem_length": _u(rng, 0.07, 0.215), "stem_radius": _u(rng, 0.006, 0.018)}
        if shape != "I":
            p.update(_bar_params(rng, shape, ""))
        return p

    return sample


def _primitive_builder(shape: str):
    name = f"primitive_{shape}"

    def build(p: dict[str, float]) -> Tool:
        bar = _bar(p, shape, "") if shape != "I" else {}
        b = add_part(Builder(), shape, 0.0, p["stem_length"], p["stem_radius"], **bar)
        return b.build(name, p, source="distractor")

    build.__name__ = build.__qualname__ = name
    build.__doc__ = f"A standalone {shape}-shaped part of cylinders, for distractors."
    return build


PRIMITIVES: dict[str, Family] = {
    f"primitive_{s}": Family(
        f"primitive_{s}", _primitive_sampler(s), _primitive_builder(s), source="distractor"
    )
    for s in SHAPES
}
"""The standalone T/L/X/I parts as families, so a distractor can have a `similar` twin."""


def primitive_part(rng: np.random.Generator, shape: str | None = None) -> Tool:
    """A standalone cylinder-based part (0.06-0.25 m along +x), shape drawn from T/L/X/I.

    Family "primitive_<shape>", source "distractor"; the I is a plain cylinder.
    """
    if shape is None:
        shape = SHAPES[int(rng.integers(len(SHAPES)))]
    return PRIMITIVES[f"primitive_{shape}"].make(rng)
