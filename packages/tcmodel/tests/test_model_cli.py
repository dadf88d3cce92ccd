"""The commands of DESIGN.md: train, eval (the report's keys), predict; bad input exits 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
import tcmodel
from tcmodel.checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from tcmodel.cli import main

REPORT_KEYS = {
    "variant",
    "samples",
    "ats",
    "ats_t",
    "ape_px",
    "ape_euclid_px",
    "rqe",
    "rot_deg",
    "rot_deg_median",
    "rot_acc_30",
    "fps",
    "box_ap50",
    "gt_boxes",
}


def test_train_writes_the_run(shard_dir, val_dir, tmp_path):
    out = tmp_path / "run"
    rc = main(
        [
            "train",
            "--shards",
            str(shard_dir / "*.mcap"),
            "--out",
            str(out),
            "--preset",
            "tiny",
            "--steps",
            "4",
            "--val",
            str(val_dir),
            "--val-every",
            "2",
            "--no-progress",
            "--variant",
            "tc-rcnn-or",
        ]
    )
    assert rc == 0
    for name in ("last.pt", "best.pt", "metrics.csv", "curves.png", "train_summary.json"):
        assert (out / name).exists(), name
    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"step", "loss", "fitness", "val_ats"} <= set(header)


def test_eval_writes_the_report(trained_ckpt, val_dir, tmp_path, capsys):
    out = tmp_path / "report.json"
    assert (
        main(["eval", "--shards", str(val_dir), "--ckpt", str(trained_ckpt), "--out", str(out)])
        == 0
    )
    report = json.loads(out.read_text())
    assert set(report) >= REPORT_KEYS
    assert report["variant"] == "tc-grcnn-sr" and report["samples"] == 6
    assert set(report["ats_t"]) == {"0.5", "0.7", "0.9"}
    assert 0 <= report["ats"] <= 1 and report["fps"] > 0
    for group in ("by_parts", "by_family"):  # every sample in exactly one group
        assert sum(g["samples"] for g in report[group].values()) == 6
    assert "TC-GRCNN(SR)" in capsys.readouterr().out


def test_eval_on_ground_truth_boxes_judges_pairs_apart_from_detection(
    trained_ckpt, val_dir, tmp_path, samples
):
    """--gt-boxes: the pair branch reads the labelled boxes, so box AP is 1 and every sample's
    geometry is scored, however poor the 3-step detector."""
    out = tmp_path / "report.json"
    args = ["eval", "--shards", str(val_dir), "--ckpt", str(trained_ckpt), "--out", str(out)]
    assert main([*args, "--gt-boxes"]) == 0
    report = json.loads(out.read_text())
    assert set(report) >= REPORT_KEYS and report["gt_boxes"] is True
    assert report["box_ap50"] == pytest.approx(1.0)
    assert report["geometry_samples"] == report["samples"] == 6
    assert 0 <= report["rot_acc_30"] <= 1 and 0 <= report["rot_deg_median"] <= 180
    assert main(args) == 0
    assert json.loads(out.read_text())["gt_boxes"] is False

    predictor = tcmodel.load(trained_ckpt)
    s = samples[0]
    p = predictor.predict_sample(s, gt_boxes=True).prediction
    assert np.allclose(p.part_boxes, [b.box for b in s.parts], atol=1e-3)
    assert np.allclose(p.tool_box, s.tool.box, atol=1e-3)
    n = len(s.parts)
    assert len(p.pairs) == n * (n - 1) // 2
    report = tcmodel.evaluate(predictor, samples[:3], gt_boxes=True)
    assert report["box_ap50"] == pytest.approx(1.0) and report["geometry_samples"] == 3


def test_eval_of_several_checkpoints_makes_a_table(trained_ckpt, val_dir, tmp_path):
    out = tmp_path / "table.json"
    ckpt = str(trained_ckpt)
    assert (
        main(
            [
                "eval",
                "--shards",
                str(val_dir),
                "--ckpt",
                ckpt,
                ckpt,
                "--out",
                str(out),
                "--limit",
                "2",
            ]
        )
        == 0
    )
    assert len(json.loads(out.read_text())) == 2
    table = out.with_suffix(".md").read_text()
    assert table.startswith("| Algorithm | ATS | ATS-T(0.5)") and table.count("TC-GRCNN(SR)") == 2


def test_predict_prints_ranked_pairs(trained_ckpt, val_dir, capsys):
    shard = next(val_dir.glob("*.mcap"))
    assert (
        main(["predict", "--ckpt", str(trained_ckpt), "--shard", str(shard), "--index", "2"]) == 0
    )
    body = json.loads(capsys.readouterr().out)
    scores = [p["score"] for p in body["pairs"]]
    assert scores == sorted(scores, reverse=True)
    n = len(body["parts"])
    assert len(body["pairs"]) == n * (n - 1) // 2
    top = body["pairs"][0]
    assert len(top["attach_uv"]) == 2 and len(top["quaternions"][0]) == 4
    assert len(top["attach_xyz"]) == 2


def test_predict_without_a_checkpoint_names_the_ways_to_give_one(
    val_dir, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)  # no shipped checkpoint found from here ...
    monkeypatch.setenv("TCMODEL_CHECKPOINT", str(tmp_path / "none.pt"))  # ... nor named
    shard = next(val_dir.glob("*.mcap"))
    assert main(["predict", "--shard", str(shard), "--index", "0"]) == 2
    assert "TCMODEL_CHECKPOINT" in capsys.readouterr().err


def test_python_api(trained_ckpt, samples):
    model = tcmodel.load(trained_ckpt)
    s = samples[0]
    result = model.predict(s.tool_depth, s.parts_depth, s.camera)
    assert result.to_dict()["tool"]["box"]
    metres = model.predict(s.tool_depth_m, s.parts_depth_m, s.camera)  # float metres work too
    assert metres.prediction.pairs.shape == result.prediction.pairs.shape


def test_exported_checkpoint_is_smaller_and_predicts_the_same(trained_ckpt, samples, tmp_path):
    out = tmp_path / "model.pt"
    assert main(["export", "--ckpt", str(trained_ckpt), "--out", str(out)]) == 0
    assert out.stat().st_size < trained_ckpt.stat().st_size / 2  # no optimiser, float16
    info = json.loads(out.with_suffix(".json").read_text())
    assert info["model_config"]["preset"] == "tiny" and info["step"] == 3
    s = samples[0]
    full = tcmodel.load(trained_ckpt).predict(s.tool_depth, s.parts_depth, s.camera).prediction
    half = tcmodel.load(out).predict(s.tool_depth, s.parts_depth, s.camera).prediction
    assert half.part_boxes.shape == full.part_boxes.shape  # (near-ties may swap ranks)
    assert abs(half.scores - full.scores).max() < 0.02


def test_an_exported_graft_says_what_was_put_in(trained_ckpt, tmp_path):
    """A checkpoint from bench/geometry/graft.py carries, beside the base's training record,
    what was grafted; the exported file's .json keeps both, so the shipped model says how its
    branch was trained."""
    ckpt = read_checkpoint(trained_ckpt)
    grafted = {"branch": "branch.pt", "how": "3,500 steps alone"}
    keep = ("model_config", "model", "step", "train_args")
    save_checkpoint(tmp_path / "g.pt", {**{k: ckpt[k] for k in keep}, "grafted": grafted})
    out = tmp_path / "model.pt"
    assert main(["export", "--ckpt", str(tmp_path / "g.pt"), "--out", str(out)]) == 0
    info = json.loads(out.with_suffix(".json").read_text())
    assert info["grafted"] == grafted and info["step"] == 3
    assert read_checkpoint(out)["grafted"] == grafted


def test_missing_checkpoint(tmp_path, val_dir, capsys):
    rc = main(
        [
            "eval",
            "--shards",
            str(val_dir),
            "--ckpt",
            str(tmp_path / "nope.pt"),
            "--out",
            str(tmp_path / "r.json"),
        ]
    )
    assert rc == 2 and "does not exist" in capsys.readouterr().err


def test_checkpoint_of_another_variant(trained_ckpt, shard_dir, tmp_path, capsys):
    with pytest.raises(CheckpointError, match=r"tc-grcnn-sr checkpoint .* not tc-rcnn-or"):
        tcmodel.load(trained_ckpt, variant="tc-rcnn-or")
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(trained_ckpt.read_bytes())
    rc = main(
        [
            "train",
            "--shards",
            str(shard_dir),
            "--out",
            str(run),
            "--preset",
            "tiny",
            "--variant",
            "tc-rcnn-or",
            "--resume",
            "--steps",
            "5",
            "--no-progress",
        ]
    )
    assert rc == 2 and "cannot resume it as tc-rcnn-or" in capsys.readouterr().err


def test_not_a_checkpoint(tmp_path, val_dir, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_text("hello")
    rc = main(
        [
            "predict",
            "--ckpt",
            str(bad),
            "--shard",
            str(next(val_dir.glob("*.mcap"))),
            "--index",
            "0",
        ]
    )
    assert rc == 2 and "not a readable tcmodel checkpoint" in capsys.readouterr().err


def test_empty_glob(tmp_path, capsys):
    rc = main(
        [
            "train",
            "--shards",
            str(tmp_path / "none-*.mcap"),
            "--out",
            str(tmp_path / "r"),
            "--preset",
            "tiny",
            "--steps",
            "1",
            "--no-progress",
        ]
    )
    assert rc == 2 and "no shards found" in capsys.readouterr().err


def test_shard_of_another_schema(trained_ckpt, val_dir, tmp_path, capsys):
    raw = next(val_dir.glob("*.mcap")).read_bytes()
    key = b"schema_version\x01\x00\x00\x002"
    i = raw.index(key) + len(key) - 1
    bad = tmp_path / "v9.mcap"
    bad.write_bytes(raw[:i] + b"9" + raw[i + 1 :])
    rc = main(
        [
            "eval",
            "--shards",
            str(bad),
            "--ckpt",
            str(trained_ckpt),
            "--out",
            str(tmp_path / "r.json"),
        ]
    )
    assert rc == 2 and "schema version 9" in capsys.readouterr().err


def test_unknown_scene_index(trained_ckpt, val_dir, capsys):
    rc = main(
        [
            "predict",
            "--ckpt",
            str(trained_ckpt),
            "--shard",
            str(next(val_dir.glob("*.mcap"))),
            "--index",
            "99",
        ]
    )
    assert rc == 2 and "no scene 99" in capsys.readouterr().err


def test_predict_takes_a_camera_dict(trained_ckpt, samples):
    from dataclasses import asdict

    s = samples[1]
    result = tcmodel.load(trained_ckpt).predict(s.tool_depth, s.parts_depth, asdict(s.camera))
    xyz = result.to_dict()["pairs"][0]["attach_xyz"]
    assert any(p is not None and p[2] > 0.5 for p in xyz)  # metres in front of the camera


def test_predicted_attach_points_in_3d_are_the_branch_s_own(trained_ckpt, samples):
    """A table-frame model regresses its attach points in 3D: `attach_xyz` is that point, which
    projects onto its attach pixel, not the surface seen there (a cut face's centre lies inside
    the part, below the surface the camera sees)."""
    s = samples[1]
    result = tcmodel.load(trained_ckpt).predict(s.tool_depth, s.parts_depth, s.camera)
    p = result.prediction
    assert p.attach_xyz is not None and p.attach_xyz.shape == (len(p.pairs), 2, 3)
    uv = s.camera.project(p.attach_xyz.reshape(-1, 3)).reshape(-1, 2, 2)
    assert np.abs(uv - p.attach_uv).max() < 0.01
    listed = result.to_dict()["pairs"][0]
    k = int(np.argmax(p.scores))
    assert np.allclose(listed["attach_xyz"], p.attach_xyz[k], atol=1e-5)


def test_outputs_are_the_model_s_own_on_the_boxes_given(trained_ckpt, samples):
    """`Predictor.outputs` is `predict`'s forward before the mapping back: one object's geometry
    per box given (the labels' boxes here), at the input size, from which `predict`'s pairs
    come."""
    s = samples[1]
    boxes = (s.tool.box, [p.box for p in s.parts])
    predictor = tcmodel.load(trained_ckpt)
    out, (sx, sy) = predictor.outputs(s.tool_depth, s.parts_depth, s.camera, boxes)
    w, h = predictor.cfg.input_size
    assert (sx, sy) == (w / s.camera.width, h / s.camera.height)
    assert out.objects.part_rotations.shape == (len(s.parts), 3, 3)
    p = predictor.predict(s.tool_depth, s.parts_depth, s.camera, boxes).prediction
    assert np.allclose(p.part_boxes, np.array([q.box for q in s.parts]), atol=1e-3)
    assert np.array_equal(p.pairs, out.sample(0)["pairs"].numpy())


def _interrupted_job(directory, listed_shards: int, n: int):
    """A job directory as a killed `tcgen shard` leaves it: some shards, a manifest saying
    `complete: false`."""
    from tcgen import GeneratorConfig
    from tcgen.shards import Manifest, ShardEntry, write_shard
    from tcmodel.synthetic import make_sample

    config = GeneratorConfig(resolution=(160, 120), noise="gaussian").to_dict()
    directory.mkdir()
    entries = []
    for i in range(listed_shards):
        name = f"shard-{i:06d}.mcap"
        info = write_shard(directory / name, [make_sample(1, k) for k in range(4 * i, 4 * i + 4)],
                           config, 1)  # fmt: skip
        entries.append(ShardEntry(name, (info.first, info.last), 4, info.bytes, info.sha256))
    Manifest("test", 1, 1, n, 4, config, entries).save(directory)
    return directory


@pytest.mark.parametrize("command", ["eval", "train"])
def test_an_incomplete_job_is_refused_unless_allowed(trained_ckpt, tmp_path, capsys, command):
    job = _interrupted_job(tmp_path / "job", 2, 12)
    out = tmp_path / ("report.json" if command == "eval" else "run")
    argv = ["--shards", str(job), "--out", str(out)]
    argv += ["--ckpt", str(trained_ckpt)] if command == "eval" else ["--preset", "tiny"]
    argv += ["--steps", "1", "--no-progress"] if command == "train" else []
    assert main([command, *argv]) == 2
    err = capsys.readouterr().err
    assert "incomplete job" in err and "lists 8 of its 12 samples" in err
    assert not (out if command == "eval" else out / "last.pt").exists()
    assert main([command, *argv, "--allow-incomplete"]) == 0
    assert "reading an incomplete job, 8 of its 12 samples" in capsys.readouterr().err
    if command == "eval":
        assert json.loads(out.read_text())["samples"] == 8


def _flip_tensor_bytes(path, count: int = 64) -> None:
    """Flip `count` bytes in the middle of the largest tensor stored in a torch zip checkpoint:
    torch loads such a file without a complaint."""
    import zipfile

    with zipfile.ZipFile(path) as z:
        info = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    data = bytearray(path.read_bytes())
    name_len, extra_len = int.from_bytes(data[info.header_offset + 26 : info.header_offset + 28],
                                         "little"), int.from_bytes(
        data[info.header_offset + 28 : info.header_offset + 30], "little")  # fmt: skip
    start = info.header_offset + 30 + name_len + extra_len + info.file_size // 2
    for i in range(start, start + count):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def test_a_checkpoint_with_flipped_bytes_is_refused(trained_ckpt, val_dir, tmp_path, capsys):
    import torch

    bad = tmp_path / "bad.pt"
    bad.write_bytes(trained_ckpt.read_bytes())
    _flip_tensor_bytes(bad)
    torch.load(bad, weights_only=True)  # torch itself notices nothing
    out = tmp_path / "report.json"
    assert main(["eval", "--shards", str(val_dir), "--ckpt", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{bad} is corrupt: its tensors do not match the sha256" in err
    assert "Traceback" not in err and not out.exists()


def test_a_checkpoint_of_the_wrong_shapes_is_named(trained_ckpt, val_dir, tmp_path, capsys):
    from tcmodel.checkpoint import read_checkpoint, save_checkpoint

    ckpt = read_checkpoint(trained_ckpt)
    name, tensor = next((k, v) for k, v in ckpt["model"].items() if v.ndim == 4)
    weights = {**ckpt["model"], name: tensor[..., :3, :3].clone()}  # a smaller kernel
    bad = save_checkpoint(
        tmp_path / "shapes.pt", {"model_config": ckpt["model_config"], "model": weights}
    )
    out = tmp_path / "report.json"
    assert main(["eval", "--shards", str(val_dir), "--ckpt", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "do not fit a tc-grcnn-sr model" in err and f"e.g. {name} is" in err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--device", "bogus"], "'bogus' is not a device"),
        (["--device", "cuda:7"], "'cuda:7':"),
        (["--limit", "-5"], "-5 is not at least 1"),
        (["--limit", "0"], "0 is not at least 1"),
    ],
)
def test_eval_refuses_bad_arguments_before_work(
    trained_ckpt, val_dir, tmp_path, capsys, extra, message
):
    out = tmp_path / "report.json"
    argv = ["eval", "--shards", str(val_dir), "--ckpt", str(trained_ckpt), "--out", str(out)]
    with pytest.raises(SystemExit) as e:
        main([*argv, *extra])
    assert e.value.code == 2
    assert message in capsys.readouterr().err and not out.exists()


def test_eval_checks_its_out_before_evaluating(trained_ckpt, val_dir, tmp_path, capsys):
    """An --out under a file: refused at once, where it was found after the whole evaluation."""
    import time

    blocker = tmp_path / "file"
    blocker.write_text("")
    out = blocker / "report.json"
    argv = ["eval", "--shards", str(val_dir), "--ckpt", str(trained_ckpt), "--out", str(out)]
    started = time.monotonic()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"cannot write {out}" in err and "Traceback" not in err
    assert "TC-GRCNN" not in capsys.readouterr().out  # no table: nothing was evaluated
    assert time.monotonic() - started < 5
    assert main([*argv[:-1], str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
