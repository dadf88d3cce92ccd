"""Shared samples: generated once per session at 320x240, so the whole suite stays small."""

from __future__ import annotations

import contextlib

import pytest
from tcgen import GeneratorConfig
from tcgen.generate import Scene, generate_scene
from tcgen.shards import write_shard
from tcrobot import PerceptionError, make_plan, oracle
from tcrobot.sim import Outcome, execute

# The model tests load tcmodel in this process after the fixtures have rendered with EGL;
# importing torch's triton into a process holding a Mesa EGL context crashes it, so torch
# comes first.
with contextlib.suppress(ImportError):
    import torchvision.ops  # noqa: F401

CONFIG = GeneratorConfig(resolution=(320, 240))
SEED = 11
N_SCENES = 48  # about 44 whose target can pass at all (labelled fitness >= 0.5)
N_SHARD = 6


@pytest.fixture(scope="session")
def generator() -> tuple[GeneratorConfig, int]:
    """The config and job seed the session's samples come from."""
    return CONFIG, SEED


@pytest.fixture(scope="session")
def scenes() -> list[Scene]:
    return [generate_scene(CONFIG, SEED, i) for i in range(N_SCENES)]


@pytest.fixture(scope="session")
def oracle_outcomes(scenes) -> list[Outcome]:
    """Every scene's oracle plan, executed; a plan that cannot be made is a failed trial,
    as `tcrobot sim` counts it."""
    out = []
    for scene in scenes:
        s = scene.sample
        try:
            plan = make_plan(oracle(s), s.parts_depth, s.camera)
        except PerceptionError as e:
            out.append(Outcome(False, 0.0, s.target.fitness, f"no plan: {e}"))
            continue
        out.append(execute(scene, plan))
    return out


@pytest.fixture(scope="session")
def shard(tmp_path_factory, scenes) -> str:
    """A shard of the first scenes, as `tcgen shard` writes them (config and seed inside)."""
    path = tmp_path_factory.mktemp("shards") / "shard-000000.mcap"
    write_shard(path, [sc.sample for sc in scenes[:N_SHARD]], CONFIG.to_dict(), SEED)
    return str(path)
