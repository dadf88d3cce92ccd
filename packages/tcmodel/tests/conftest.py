"""Fixtures: synthetic samples (blocks on a table, see tcmodel.synthetic) and shards of them
written with tcgen's own writer, so the tests read data through the same reader as training;
and samples of tcgen's own generator, for what synthetic blocks cannot show."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tcgen import GeneratorConfig, Sample
from tcgen.generate import generate_sample
from tcgen.shards import write_shard
from tcmodel.synthetic import make_sample

CONFIG = GeneratorConfig(resolution=(160, 120), noise="gaussian")


def write_synthetic_shards(directory: Path, n: int, per_shard: int, seed: int = 1) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for first in range(0, n, per_shard):
        path = directory / f"shard-{first // per_shard:06d}.mcap"
        samples = [make_sample(seed, i) for i in range(first, min(n, first + per_shard))]
        write_shard(path, samples, CONFIG.to_dict(), seed)
        paths.append(path)
    return paths


@pytest.fixture(autouse=True)
def _seed_and_one_thread():
    """One intra-op thread: these models are small, and on a busy 2-core machine OpenMP's
    spinning threads made a training step ten times slower than one thread."""
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def samples() -> list[Sample]:
    return [make_sample(1, i) for i in range(16)]


@pytest.fixture(scope="session")
def generated_samples() -> list[Sample]:
    """16 samples of tcgen's generator (pybullet scenes, rendered depth, kinect noise) at
    160x120: about a second to make."""
    config = GeneratorConfig(resolution=(160, 120))
    return [generate_sample(config, 21, i) for i in range(16)]


@pytest.fixture(scope="session")
def shard_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """24 synthetic samples in 3 shards of 8."""
    d = tmp_path_factory.mktemp("shards")
    write_synthetic_shards(d, 24, 8)
    return d


@pytest.fixture(scope="session")
def val_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """6 held-out samples (another seed) in one shard."""
    d = tmp_path_factory.mktemp("val")
    write_synthetic_shards(d, 6, 6, seed=2)
    return d


@pytest.fixture(scope="session")
def trained_ckpt(tmp_path_factory: pytest.TempPathFactory, shard_dir: Path) -> Path:
    """A tiny tc-grcnn-sr checkpoint after a few steps: for eval, predict and bad-input tests."""
    from tcmodel.train import TrainArgs, train

    out = tmp_path_factory.mktemp("run")
    train(
        TrainArgs(
            shards=str(shard_dir), out=out, preset="tiny", steps=3, batch_size=2, progress=False
        )
    )
    return out / "last.pt"
