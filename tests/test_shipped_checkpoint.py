"""The checkpoint the repository ships (docs/results.md): small, described, the default, and
trained: it finds the parts of the sample shard, which an untrained model does not."""

from __future__ import annotations

import json
from pathlib import Path

import tcmodel
from tcmodel.evaluate import iter_samples
from tcrobot.cli import main as tcrobot

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "datasets" / "checkpoints" / "default"
SAMPLES = ROOT / "datasets" / "samples" / "kinect-320x240"
# the shipped model scores 0.73 on the sample shard, an untrained one 0.0
BOX_AP50_AT_LEAST = 0.5


def test_shipped_checkpoint_is_small_and_described():
    assert (SHIPPED / "model.pt").stat().st_size < 50e6
    info = json.loads((SHIPPED / "model.json").read_text())
    report = json.loads((SHIPPED / "eval.json").read_text())
    assert report["variant"] == info["model_config"]["variant"]
    assert report["preset"] == info["model_config"]["preset"] == "small"
    assert report["samples"] == 500 and info["weights"] == "float16"
    assert (SHIPPED / "curves.png").is_file()


def test_the_shipped_checkpoint_is_the_default(monkeypatch):
    monkeypatch.delenv("TCMODEL_CHECKPOINT", raising=False)
    assert tcmodel.default_checkpoint().resolve() == (SHIPPED / "model.pt").resolve()


def test_the_shipped_model_is_trained():
    model = tcmodel.load(SHIPPED / "model.pt")
    report = tcmodel.evaluate(model, iter_samples(SAMPLES))
    assert report["samples"] == 20
    assert report["box_ap50"] > BOX_AP50_AT_LEAST


def test_tcrobot_plans_with_it_by_default(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("TCMODEL_CHECKPOINT", raising=False)
    out = tmp_path / "plan.json"
    rc = tcrobot(["plan", "--shard", str(SAMPLES), "--index", "0", "--out", str(out)])
    assert rc in (0, 1), capsys.readouterr().err  # 1: a plan that cannot be executed
    assert json.loads(out.read_text())["schema_version"] == 1
