"""`tcrobot plan` and `tcrobot sim` as a user (or a robot program) calls them."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from tcgen.geometry import apply
from tcgen.shards import ShardReader, read_sample, write_shard
from tcgen.tools.base import to_arrays
from tcrobot.cli import main


def test_plan_from_a_shard_sample(shard, scenes, tmp_path, capsys):
    out, picture = tmp_path / "plan.json", tmp_path / "plan.png"
    argv = ["plan", "--oracle", "--shard", shard, "--index", "1"]
    rc = main([*argv, "--out", str(out), "--picture", str(picture)])
    assert rc in (0, 1)
    plan = json.loads(out.read_text())
    assert plan["frame"] == "world" and plan["schema_version"] == 1
    sample = scenes[1].sample
    assert plan["pair"] == sample.target.parts and plan["feasible"] == (rc == 0)
    assert len(plan["parts"]) == 2 and plan["reference_footprint"]
    for part in plan["parts"]:
        assert set(part) >= {"index", "pick", "place", "grasp", "rotation", "attach_point"}
        q = part["place"]["orientation"]
        assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-5
        # the pick is on the part as it lies on the table (world frame, metres)
        vertices, _ = to_arrays(scenes[1].table.candidates[part["index"]].solid)
        world = apply(scenes[1].parts_world[part["index"]], vertices)
        lo, hi = world.min(axis=0) - 0.005, world.max(axis=0) + 0.005
        assert np.all(lo <= part["pick"]["position"]) and np.all(part["pick"]["position"] <= hi)
    image = cv2.imread(str(picture))
    assert image is not None and image.shape[1] > image.shape[0]
    assert "wrote" in capsys.readouterr().out


def test_sim_report_by_part_count(shard, tmp_path):
    out = tmp_path / "report.json"
    rc = main(["sim", "--oracle", "--shards", shard, "--out", str(out), "--workers", "2"])
    assert rc == 0
    report = json.loads(out.read_text())
    assert set(report["by_parts"]) == {"3", "4", "5", "6"}
    assert report["total"]["trials"] == 6
    assert sum(r["trials"] for r in report["by_parts"].values()) == 6
    for r in [*report["by_parts"].values(), report["total"]]:
        assert set(r) >= {"trials", "successes", "rate"}
    assert report["total"]["successes"] >= 5
    table = out.with_suffix(".md").read_text()
    assert table.startswith("| Algorithm | 3 | 4 | 5 | 6 | Total |") and "| oracle |" in table


def _write_raw(sample, folder):
    cv2.imwrite(str(folder / "tool.png"), sample.tool_depth)
    np.save(folder / "parts.npy", sample.parts_depth.astype(np.float32) / 1000.0)
    (folder / "camera.json").write_text(json.dumps(asdict(sample.camera)))
    return [
        *("--tool-depth", str(folder / "tool.png")),
        *("--parts-depth", str(folder / "parts.npy")),
        *("--camera", str(folder / "camera.json")),
    ]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--oracle", "--ckpt", "x.pt"], "one of --ckpt FILE or --oracle, not both"),
        (["--oracle", "RAW"], "--oracle needs a sample's labels"),
        (["--ckpt", "missing.pt", "RAW"], "missing.pt: no such checkpoint"),
        (["--oracle", "--shard", "SHARD"], "--shard and --index go together"),
        (["--oracle", "--shard", "nowhere/*.mcap", "--index", "0"], "no shards match"),
        (["--oracle", "--shard", "SHARD", "--index", "99"], "no scene 99"),
    ],
)
def test_plan_usage_errors(shard, tmp_path, capsys, args, message):
    raw = _write_raw(read_sample(shard, 0), tmp_path)
    argv = ["plan", "--out", str(tmp_path / "p.json")]
    for a in args:
        argv += raw if a == "RAW" else [shard if a == "SHARD" else a]
    assert main(argv) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("spoil", "message"),
    [
        ("size", "depth is 160x120 but the camera is 320x240"),
        ("zero", "all zero"),
        ("camera", "missing the field 'K'"),
    ],
)
def test_plan_bad_raw_inputs(shard, tmp_path, capsys, spoil, message):
    sample = read_sample(shard, 0)
    raw = _write_raw(sample, tmp_path)
    if spoil == "size":
        cv2.imwrite(str(tmp_path / "tool.png"), sample.tool_depth[::2, ::2].copy())
    elif spoil == "zero":
        np.save(tmp_path / "parts.npy", np.zeros((240, 320), np.float32))
    else:
        camera = asdict(sample.camera)
        del camera["K"]
        (tmp_path / "camera.json").write_text(json.dumps(camera))
    model = tmp_path / "model.pt"  # never opened: the inputs are checked first
    model.write_bytes(b"")
    rc = main(["plan", "--ckpt", str(model), *raw, "--out", str(tmp_path / "p.json")])
    assert rc == 2
    assert message in capsys.readouterr().err


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """An untrained tiny TC-GRCNN: what it predicts does not matter, only that both paths agree."""
    torch = pytest.importorskip("torch")
    try:
        from tcmodel.checkpoint import save_checkpoint
        from tcmodel.config import model_config
        from tcmodel.model import TCGRCNN
    except ImportError as e:  # tcmodel is written beside this package
        pytest.skip(f"tcmodel has no checkpoint API yet: {e}")
    cfg = model_config("tc-grcnn-sr", "tiny")
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, {"model_config": cfg.to_dict(), "model": TCGRCNN(cfg).state_dict()})
    return str(path)


def test_raw_files_and_the_shard_give_the_same_model_plan(shard, tiny_checkpoint, tmp_path, capsys):
    raw = _write_raw(read_sample(shard, 2), tmp_path)
    a, b = tmp_path / "from_shard.json", tmp_path / "from_files.json"
    rc_a = main(
        ["plan", "--ckpt", tiny_checkpoint, "--shard", shard, "--index", "2", "--out", str(a)]
    )
    err_a = capsys.readouterr().err
    rc_b = main(["plan", "--ckpt", tiny_checkpoint, *raw, "--out", str(b)])
    err_b = capsys.readouterr().err
    assert rc_a == rc_b and err_a == err_b
    if rc_a != 2:
        assert json.loads(a.read_text()) == json.loads(b.read_text())


def test_a_table_frame_model_s_attach_points_reach_the_planner_in_3d(shard, tiny_checkpoint):
    """The table-frame branch regresses each attach point in 3D; the planner takes that point as
    it takes the oracle's, rather than estimating one from the pixel."""
    import tcmodel
    from tcrobot.prediction import from_tcmodel

    s = read_sample(shard, 2)
    result = tcmodel.load(tiny_checkpoint).predict(s.tool_depth, s.parts_depth, s.camera)
    p = result.prediction
    top = int(np.argmax(p.scores))
    prediction = from_tcmodel(result)
    assert prediction.attach_xyz is not None
    assert np.allclose(prediction.attach_xyz, p.attach_xyz[top])
    assert np.allclose(s.camera.project(prediction.attach_xyz), prediction.attach_uv, atol=0.01)


def test_plan_without_a_source_uses_the_default_checkpoint(
    shard, tiny_checkpoint, tmp_path, monkeypatch, capsys
):
    named, default = tmp_path / "named.json", tmp_path / "default.json"
    argv = ["plan", "--shard", shard, "--index", "2"]
    rc_named = main([*argv, "--ckpt", tiny_checkpoint, "--out", str(named)])
    err_named = capsys.readouterr().err
    monkeypatch.setenv("TCMODEL_CHECKPOINT", tiny_checkpoint)
    assert main([*argv, "--out", str(default)]) == rc_named
    assert capsys.readouterr().err == err_named
    if rc_named != 2:
        assert json.loads(default.read_text()) == json.loads(named.read_text())


def test_plan_with_a_default_checkpoint_that_is_not_there(shard, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("TCMODEL_CHECKPOINT", str(tmp_path / "gone.pt"))
    argv = ["plan", "--shard", shard, "--index", "0", "--out", str(tmp_path / "p.json")]
    assert main(argv) == 2
    assert "TCMODEL_CHECKPOINT" in capsys.readouterr().err and not (tmp_path / "p.json").exists()


def test_sim_compares_sources_in_one_table(shard, tiny_checkpoint, tmp_path, capsys):
    out, pictures = tmp_path / "report.json", tmp_path / "built"
    argv = ["sim", "--oracle", "--ckpt", tiny_checkpoint, "--shards", shard, "--out", str(out)]
    assert main([*argv, "--workers", "1", "--limit", "2", "--pictures", str(pictures)]) == 0
    runs = json.loads(out.read_text())["runs"]
    assert [r["source"] for r in runs] == ["oracle", tiny_checkpoint]
    assert all(r["total"]["trials"] == 2 for r in runs)
    rows = out.with_suffix(".md").read_text().splitlines()
    assert len(rows) == 4 and rows[2].startswith("| oracle |") and "/tiny |" in rows[3]
    printed = capsys.readouterr().out
    assert f"oracle: built {runs[0]['total']['successes']} of 2 samples" in printed
    # a picture for each plan that reached pybullet, named by its source; none for the others
    drawn = [r for run in runs for r in run["samples"] if "picture" in r]
    assert {r["source"] for r in drawn} == {"oracle"}  # the oracle's plans are all made here
    assert {p.name for p in pictures.iterdir()} == {Path(r["picture"]).name for r in drawn}
    assert all(Path(r["picture"]).name.startswith("oracle-") for r in runs[0]["samples"])
    assert all("sim_ms" in r for r in drawn)
    assert all("sim_ms" in r for r in runs[1]["samples"] if "picture" in r)
    assert "its best build" in printed.split("oracle: built")[1].splitlines()[0]


def test_sim_refuses_samples_tcgen_does_not_rebuild(scenes, generator, tmp_path):
    """A shard whose config is not the one its samples came from: no trial on wrong geometry."""
    path = tmp_path / "shard-000000.mcap"
    config, seed = generator
    write_shard(path, [scenes[0].sample], {**config.to_dict(), "noise": "none"}, seed)
    out = tmp_path / "report.json"
    assert (
        main(["sim", "--oracle", "--shards", str(path), "--out", str(out), "--workers", "1"]) == 2
    )
    report = json.loads(out.read_text())
    assert report["total"]["trials"] == 0
    assert "rebuild differs" in report["errors"][0]["error"]


def test_sim_with_a_checkpoint_that_is_not_one(shard, tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    argv = ["sim", "--ckpt", str(bad), "--shards", shard, "--out", str(tmp_path / "r.json")]
    assert main(argv) == 2
    assert "cannot use checkpoint" in capsys.readouterr().err


def _corrupt_scene(path: Path, scene_index: int) -> None:
    """Flip a byte in the middle of one sample's chunk: that sample, and only it, is unreadable."""
    with ShardReader(path) as r:
        chunk = r._chunks[r.scene_indices.index(scene_index)]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("workers", ["1", "2"])
def test_sim_over_a_corrupt_sample_keeps_the_others(scenes, generator, tmp_path, workers):
    """One corrupt sample among three: the run ends (it hung with a pool, since ShardError did
    not pickle), names the sample, exits 2 and still reports the two it could try."""
    path = tmp_path / "shard-000000.mcap"
    config, seed = generator
    write_shard(path, [sc.sample for sc in scenes[:3]], config.to_dict(), seed)
    _corrupt_scene(path, 1)
    out = tmp_path / "report.json"
    argv = ["sim", "--oracle", "--shards", str(path), "--out", str(out), "--workers", workers]
    run = subprocess.run(
        [sys.executable, "-m", "tcrobot.cli", *argv], capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr
    assert "scene 1" in run.stderr and "corrupt" in run.stderr
    report = json.loads(out.read_text())
    assert report["total"]["trials"] == 2
    assert [(e["scene_index"], "corrupt" in e["error"]) for e in report["errors"]] == [(1, True)]


def test_sim_refuses_an_incomplete_job_unless_allowed(scenes, generator, tmp_path, capsys):
    """A job directory a kill left at 2 of its 5 samples is not taken for the whole job."""
    from tcgen.shards import Manifest, ShardEntry

    config, seed = generator
    job = tmp_path / "job"
    job.mkdir()
    info = write_shard(job / "shard-000000.mcap", [s.sample for s in scenes[:2]],
                       config.to_dict(), seed)  # fmt: skip
    entry = ShardEntry("shard-000000.mcap", (0, 1), 2, info.bytes, info.sha256)
    Manifest("test", 1, seed, 5, 2, config.to_dict(), [entry]).save(job)
    out = tmp_path / "report.json"
    argv = ["sim", "--oracle", "--shards", str(job), "--out", str(out), "--workers", "1"]
    assert main(argv) == 2
    assert "lists 2 of its 5 samples" in capsys.readouterr().err and not out.exists()
    assert main([*argv, "--allow-incomplete"]) == 0
    assert "reading an incomplete job, 2 of its 5 samples" in capsys.readouterr().err
    assert json.loads(out.read_text())["total"]["trials"] == 2
