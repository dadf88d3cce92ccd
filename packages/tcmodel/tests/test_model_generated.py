"""End to end on samples of tcgen's own generator (pybullet scenes, rendered depth, kinect
noise), written with its shard writer: train a few steps, evaluate, predict."""

from __future__ import annotations

import json

import pytest
from tcgen import GeneratorConfig
from tcgen.generate import generate_sample
from tcgen.shards import write_shard
from tcmodel.cli import main

CONFIG = GeneratorConfig(resolution=(160, 120))


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    d = tmp_path_factory.mktemp("generated")
    write_shard(
        d / "train.mcap", [generate_sample(CONFIG, 11, i) for i in range(6)], CONFIG.to_dict(), 11
    )
    write_shard(
        d / "test.mcap", [generate_sample(CONFIG, 12, i) for i in range(3)], CONFIG.to_dict(), 12
    )
    return d


def test_train_eval_predict_on_generated_shards(generated, tmp_path, capsys):
    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--shards",
                str(generated / "train.mcap"),
                "--out",
                str(run),
                "--preset",
                "tiny",
                "--steps",
                "3",
                "--no-progress",
            ]
        )
        == 0
    )
    report = tmp_path / "report.json"
    assert (
        main(
            [
                "eval",
                "--shards",
                str(generated / "test.mcap"),
                "--ckpt",
                str(run / "last.pt"),
                "--out",
                str(report),
            ]
        )
        == 0
    )
    body = json.loads(report.read_text())
    assert body["samples"] == 3 and 0 <= body["ats"] <= 1
    capsys.readouterr()
    assert (
        main(
            [
                "predict",
                "--ckpt",
                str(run / "last.pt"),
                "--shard",
                str(generated / "test.mcap"),
                "--index",
                "1",
            ]
        )
        == 0
    )
    assert json.loads(capsys.readouterr().out)["pairs"]
