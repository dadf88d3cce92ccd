"""Drawing the candidate set: the target construction, hard distractors, plain distractors.

Hard distractors are what make the pair choice depend on the whole table (the paper's point):
a second cut of the same tool, a similar part swapped in, a rescaled copy, and sometimes the
best pair's part taken away so that the runner-up is the answer.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .construct import (
    RESCALED_RANGES,
    SCALE_RANGE,
    Candidate,
    Cut,
    Table,
    best_pair,
    centre_of_mass,
    cut_tool,
    free_part,
    pair_fitness,
    random_cut,
    rescaled,
    role_part,
)
from .tools import FAMILIES, Tool

P_JOINT_CUT = 0.7  # model-combination tools cut where their parts were joined
P_SECOND_CUT = 0.3
P_SUBSTITUTE = 0.35
P_RESCALED = 0.3
P_DROP_BEST = 0.2
P_PRIMITIVE_DISTRACTOR = 0.5

ToolMaker = Callable[[np.random.Generator], Tool]


def draw_table(
    rng: np.random.Generator,
    tool: Tool,
    n_parts: int,
    margin: float,
    min_fitness: float,
    other_tool: ToolMaker,
    primitive: ToolMaker,
) -> Table | None:
    """Candidates for `tool`, in random order, with fitness and a target; None to redraw.

    None also when the target's fitness is under `min_fitness` (a target nobody can build).
    """
    cut = _construction_cut(tool, rng)
    if cut is None:
        return None
    joints = [cut.joint]
    scales = rng.uniform(*SCALE_RANGE, size=2)
    candidates = [role_part(tool, cut, r, scales[r], "cut", 0) for r in (0, 1)]
    candidates += _hard_distractors(rng, tool, cut, candidates, joints)
    fitness = pair_fitness(tool, joints, candidates)

    alive = list(range(len(candidates)))
    target = _resolve_target(fitness, alive, margin, rng)
    if target is None or fitness[target] < min_fitness:
        return None
    alive = _trim(alive, target, n_parts, rng)
    while len(alive) < n_parts:
        candidates.append(_plain_distractor(rng, other_tool, primitive))
        alive.append(len(candidates) - 1)

    order = rng.permutation(alive)
    table_candidates = [candidates[k] for k in order]
    new_index = {int(old): new for new, old in enumerate(order)}
    table_fitness = {}
    for a in range(len(order)):
        for b in range(a + 1, len(order)):
            i, j = sorted((int(order[a]), int(order[b])))
            table_fitness[(a, b)] = fitness.get((i, j), 0.0)
    t = tuple(sorted((new_index[target[0]], new_index[target[1]])))
    return Table(tool, joints, table_candidates, table_fitness, t)


def _construction_cut(tool: Tool, rng: np.random.Generator) -> Cut | None:
    """The target construction's cut: a model-combination tool is mostly split at its joint
    (its parts are then the T/L/X/I parts it was combined from, as in the paper)."""
    if tool.joint_x is not None and rng.random() < P_JOINT_CUT:
        cut = cut_tool(tool, np.array([1.0, 0.0, 0.0]), _joint_fraction(tool))
        if cut is not None:
            return cut
    return random_cut(tool, rng)


def _joint_fraction(tool: Tool) -> float:
    lo, hi = tool.bounds
    return (tool.joint_x - lo[0]) / (hi[0] - lo[0])


def _fraction_like(similar: Tool, tool: Tool, cut: Cut) -> float:
    """Where to cut a similar tool so its part matches the original's: at its own joint if
    the original was cut at its joint, else at the same fraction of its length."""
    if tool.joint_x is not None and abs(cut.fraction - _joint_fraction(tool)) < 1e-12:
        return _joint_fraction(similar)
    return cut.fraction


def _hard_distractors(
    rng: np.random.Generator,
    tool: Tool,
    cut: Cut,
    parts: list[Candidate],
    joints: list[np.ndarray],
) -> list[Candidate]:
    out: list[Candidate] = []
    if rng.random() < P_SECOND_CUT:
        second = random_cut(tool, rng)
        if second is not None:
            joints.append(second.joint)
            c = len(joints) - 1
            roles = (0, 1) if rng.random() < 0.6 else (int(rng.integers(2)),)
            out += [
                role_part(tool, second, r, rng.uniform(*SCALE_RANGE), "second_cut", c)
                for r in roles
            ]
    family = FAMILIES.get(tool.family)
    if family is not None and rng.random() < P_SUBSTITUTE:
        similar = family.similar(tool.params, rng)
        sub_cut = cut_tool(similar, cut.normal, _fraction_like(similar, tool, cut))
        if sub_cut is not None:
            role = int(rng.integers(2))
            part = role_part(similar, sub_cut, role, rng.uniform(*SCALE_RANGE), "substitute", 0)
            out.append(part)
    if rng.random() < P_RESCALED:
        lo, hi = RESCALED_RANGES[int(rng.integers(2))]
        out.append(rescaled(parts[int(rng.integers(2))], rng.uniform(lo, hi)))
    return out


def _ranked(fitness: dict[tuple[int, int], float], alive: list[int]) -> dict:
    keep = set(alive)
    return {p: f for p, f in fitness.items() if p[0] in keep and p[1] in keep}


def _resolve_target(
    fitness: dict[tuple[int, int], float],
    alive: list[int],
    margin: float,
    rng: np.random.Generator,
) -> tuple[int, int] | None:
    """Pick the target, dropping candidates (in `alive`) until it leads by the margin.

    With P_DROP_BEST, one part of the best pair is left off the table first, so that the
    answer is the next construction (the paper's Fig. 1 case), when there is one.
    """
    ranked = sorted(_ranked(fitness, alive).items(), key=lambda kv: kv[1], reverse=True)
    if rng.random() < P_DROP_BEST and len(ranked) > 1:
        best = ranked[0][0]
        dropped = best[int(rng.integers(2))]
        rest = [k for k in alive if k != dropped]
        if max(_ranked(fitness, rest).values(), default=0.0) > 0:
            alive[:] = rest
    while True:
        live = _ranked(fitness, alive)
        target = best_pair(live, margin)
        if target is not None:
            return target
        ranked = sorted(live.items(), key=lambda kv: kv[1], reverse=True)
        if len(ranked) < 2 or ranked[0][1] <= 0:
            return None
        # the runner-up is too close: take away its part that the leader does not use
        leader, runner = ranked[0][0], ranked[1][0]
        extra = [k for k in runner if k not in leader]
        if not extra:
            return None
        alive.remove(extra[0])


def _trim(alive: list[int], target: tuple[int, int], n_parts: int, rng) -> list[int]:
    """At most n_parts candidates, always keeping the target pair."""
    others = [k for k in alive if k not in target]
    keep = max(0, n_parts - 2)
    if len(others) > keep:
        others = sorted(rng.choice(others, size=keep, replace=False).tolist())
    return [*target, *others]


def _plain_distractor(rng: np.random.Generator, other_tool: ToolMaker, primitive) -> Candidate:
    """A primitive T/L/X/I part, or one half of a random other tool."""
    if rng.random() < P_PRIMITIVE_DISTRACTOR:
        return free_part(primitive(rng), "distractor")
    tool = other_tool(rng)
    cut = random_cut(tool, rng)
    if cut is None:
        return free_part(tool, "distractor")
    half = role_part(tool, cut, int(rng.integers(2)), rng.uniform(*SCALE_RANGE), "distractor", -1)
    half.roles = []
    return free_part_from(half)


def free_part_from(part: Candidate) -> Candidate:
    """Re-origin a role-less part at its centre of mass, like every other distractor."""
    com = centre_of_mass(part.solid)
    return Candidate(
        part.family,
        part.source,
        part.solid.translate(tuple(-com)),
        [p - com for p in part.pieces],
    )
