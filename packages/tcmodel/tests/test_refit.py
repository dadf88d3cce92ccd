"""`tcmodel refit`: a model's pair size and family terms fitted again on its recorded outputs."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from tcmodel.checkpoint import read_checkpoint, save_checkpoint
from tcmodel.cli import main
from tcmodel.config import model_config
from tcmodel.evaluate import evaluate, iter_samples
from tcmodel.model import TCGRCNN
from tcmodel.predict import Predictor, load
from tcmodel.refit import Record, RefitError, ats, fit, record, refit, with_both_terms
from tcmodel.train import TrainArgs, train


def test_refit_saves_the_model_it_scored(trained_ckpt, shard_dir, val_dir, tmp_path):
    """The saved model, run the whole way on the validation samples' labelled boxes, scores what
    the fit measured on its record of them, and never below the model's own terms: the record
    is the model's outputs, and the fit keeps the run's terms where no epoch beats them."""
    summary = refit(
        trained_ckpt,
        iter_samples(shard_dir),
        list(iter_samples(val_dir)),
        tmp_path / "refit.pt",
        epochs=3,
    )
    assert summary["train_samples"] == 24 and summary["val_samples"] == 6
    assert len(summary["val_ats_by_epoch"]) == len(summary["val_ats_t0.9_by_epoch"]) == 3
    assert summary["val_ats"] >= summary["start_val_ats"]
    refitted = evaluate(load(tmp_path / "refit.pt"), iter_samples(val_dir), gt_boxes=True)
    assert refitted["ats"] == pytest.approx(summary["val_ats"])
    own = evaluate(load(trained_ckpt), iter_samples(val_dir), gt_boxes=True)
    assert own["ats"] == pytest.approx(summary["start_val_ats"])
    saved = read_checkpoint(tmp_path / "refit.pt")
    assert "tcmodel refit" in saved["grafted"]["pair_terms"]
    assert saved["step"] == read_checkpoint(trained_ckpt)["step"]  # the run's record kept


def test_the_fit_learns_its_record(trained_ckpt, generated_samples):
    """Fitted and scored on the same record of 16 of tcgen's scenes, whose parts' sizes tell
    the target pair, the terms choose it better than the model's fitness head alone: the fit
    trains what it scores."""
    model = with_both_terms(read_checkpoint(trained_ckpt))
    r = record(model, generated_samples)
    assert len(r) == 16 and int(r.right.sum()) == 16  # one target pair a sample
    _, history = fit(model.cfg, r, r, epochs=40, batch=8, lr=3e-3)
    assert history["best_epoch"] > 0
    assert history["val_ats"] >= 0.9 > ats(None, r)


def test_the_fit_keeps_the_epoch_of_the_score_it_is_told(trained_ckpt, generated_samples):
    """Kept by ATS the fit keeps the first epoch of its best validation ATS; kept by ATS-T(0.9)
    a later one, where the terms choose as well and more surely: each the first epoch of its
    own score's best, and the two apart on this record."""
    model = with_both_terms(read_checkpoint(trained_ckpt))
    r = record(model, generated_samples)
    kept = {}
    for above in (0.0, 0.9):
        _, h = fit(model.cfg, r, r, epochs=40, batch=8, lr=3e-3, keep_above=above)
        by = h["val_ats_t0.9_by_epoch"] if above else h["val_ats_by_epoch"]
        assert h["best_epoch"] == by.index(max(by)) + 1
        assert (h["val_ats_t0.9"] if above else h["val_ats"]) == pytest.approx(max(by))
        kept[h["kept_by"]] = h["best_epoch"]
    assert kept["ATS"] < kept["ATS-T(0.9)"]
    with pytest.raises(ValueError, match="keep_above"):
        fit(model.cfg, r, r, epochs=1, keep_above=1.0)


def test_a_records_batch_holds_its_samples_pairs_and_objects_in_order():
    """A batch of samples 0, 2 and 3 of a record of 3, 5, 2, 1 and 4 parts holds their pairs
    (3 + 1 + 0 of 20) and their parts (3 + 2 + 1 of 15), end to end, and their tools: what the
    fit's epochs are drawn from, sliced without scanning the whole record."""
    counts = [3, 5, 2, 1, 4]
    parts, pairs = sum(counts), sum(n * (n - 1) // 2 for n in counts)
    whole = Record(
        counts,
        torch.arange(pairs, dtype=torch.float),
        torch.arange(pairs) % 3 == 0,
        torch.arange(parts, dtype=torch.float)[:, None].repeat(1, 4),
        torch.arange(parts, dtype=torch.float)[:, None],
        torch.arange(parts),
        torch.arange(5, dtype=torch.float)[:, None],
        torch.arange(5, dtype=torch.float)[:, None],
        torch.arange(5),
    )
    b = whole.batch(torch.tensor([0, 2, 3]))
    assert b.counts == [3, 2, 1]
    assert b.base.tolist() == [0, 1, 2, 13]  # sample 0's three pairs, then sample 2's one
    assert b.right.tolist() == [True, False, False, False]
    assert b.part_family.tolist() == [0, 1, 2, 8, 9, 10]
    assert b.part_emb[:, 0].tolist() == [0, 1, 2, 8, 9, 10]
    assert b.tool_family.tolist() == [0, 2, 3]
    assert b.pairs.tolist() == [[0, 1], [0, 2], [1, 2], [0, 1]] and b.owner.tolist() == [0, 0, 0, 1]
    some = torch.tensor([1, 3])  # 5 parts then 1: pairs 3 to 12 and none
    part_of = torch.repeat_interleave(torch.arange(5), torch.tensor(counts))
    keep, parts = torch.isin(whole.owner, some), torch.isin(part_of, some)
    b = whole.batch(some)
    assert torch.equal(b.base, whole.base[keep]) and torch.equal(
        b.part_size, whole.part_size[parts]
    )
    assert len(whole.batch(torch.tensor([3])).base) == 0  # a sample of one part has no pair


def test_a_batched_record_is_the_record_of_one_sample_at_a_time(trained_ckpt, generated_samples):
    """Samples with 3 to 6 parts, recorded 5 a forward (the last forward one), give what one a
    forward gives: the batch lists its samples' pairs and objects end to end, as the record does.
    A batch of samples with boxes and without is refused, not run on half its boxes."""
    model = with_both_terms(read_checkpoint(trained_ckpt))
    alone, batched = (
        record(model, generated_samples, batch=1),
        record(model, generated_samples, batch=5),
    )
    assert len({len(s.parts) for s in generated_samples}) > 1  # unequal samples share a forward
    assert batched.counts == alone.counts and torch.equal(batched.right, alone.right)
    s = generated_samples[0]
    boxes = (s.tool.box, [p.box for p in s.parts])
    predictor = Predictor(model, model.cfg)
    with pytest.raises(ValueError, match="all have boxes or none"):
        predictor.forward(
            [
                predictor.prepare(s.tool_depth, s.parts_depth, s.camera, boxes),
                predictor.prepare(s.tool_depth, s.parts_depth, s.camera),
            ]
        )
    # a batch of five takes other kernels than one sample: rounding, carried through the
    # trained layers, reaches 1e-3 of an output's scale (`make test` saw 3.7e-4 and 1.4e-3 on
    # this machine); a sample's outputs mixed with another's would differ by that scale
    for name in ("base", "part_emb", "part_size", "tool_emb", "tool_size"):
        one = getattr(alone, name)
        scale = max(float(one.abs().max()), 1.0)
        torch.testing.assert_close(getattr(batched, name), one, atol=3e-3 * scale, rtol=0)


def test_the_record_leaves_out_the_looks_that_only_place_the_attach_point(generated_samples):
    """The third looks (the close-up on the attach point, the face) feed no size the terms read
    unless they read the ends: the record leaves them out and records what the whole model
    outputs, and the model has them again afterwards."""
    cfg = dataclasses.replace(
        model_config("tc-grcnn-sr", "tiny"), table_refine=0.1, table_face=True
    )
    torch.manual_seed(0)
    model = TCGRCNN(cfg).eval()
    looks = model.geometry.part_face, model.geometry.part_refine
    calls = []

    def counted(look):
        def embed(*args):
            calls.append(look)
            return type(look).embed(look, *args)

        return embed

    for look in looks:
        look.embed = counted(look)  # a look runs its net's `embed`, not its forward
    recorded = record(model, generated_samples[:3])
    assert not calls
    assert (model.geometry.part_face, model.geometry.part_refine) == looks
    predictor = Predictor(model, cfg)
    with torch.no_grad():
        out = predictor.forward([predictor.prepare_sample(s, True) for s in generated_samples[:3]])
    assert set(calls) == set(looks)  # the whole model looks three times
    assert torch.equal(recorded.part_emb, out.objects.part_poses.embedding)
    assert torch.equal(recorded.part_size, out.objects.part_poses.sizes)
    assert torch.equal(recorded.tool_emb, out.objects.tool_poses.embedding)


def test_a_model_without_the_terms_gets_them(shard_dir, val_dir, tmp_path):
    """A run trained without the two terms is refitted with new ones (its other weights kept);
    there are no terms of its own to keep."""
    base = dict(shards=str(shard_dir), preset="tiny", steps=2, batch_size=2, progress=False)
    train(
        TrainArgs(
            out=tmp_path / "run",
            model_overrides={"pair_size": False, "pair_family": False},
            **base,
        )
    )
    summary = refit(
        tmp_path / "run" / "last.pt",
        iter_samples(shard_dir, 8),
        iter_samples(val_dir),
        tmp_path / "refit.pt",
        epochs=1,
    )
    assert summary["start_val_ats"] is None and summary["best_epoch"] == 1
    cfg = read_checkpoint(tmp_path / "refit.pt")["config"]
    assert cfg.pair_size and cfg.pair_family
    before = read_checkpoint(tmp_path / "run" / "last.pt")["model"]
    after = read_checkpoint(tmp_path / "refit.pt")["model"]
    assert all(torch.equal(after[k], v) for k, v in before.items())


def test_a_refit_with_the_ends_saves_new_terms_that_read_them(
    trained_ckpt, shard_dir, val_dir, tmp_path
):
    """`--ends`: the terms are new (the model's own read fewer sizes, so there are none to
    keep), and the saved model, run the whole way, measures the ends as the record did: it
    scores what the fit measured. Refitted again, its own terms are kept where no epoch beats
    them."""
    out = tmp_path / "ends.pt"
    args = ["refit", "--ckpt", str(trained_ckpt), "--shards", str(shard_dir), "--val",
            str(val_dir), "--out", str(out), "--samples", "8", "--epochs", "2", "--ends",
            "--no-progress"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["ends"] and summary["start_val_ats"] is None
    saved = read_checkpoint(out)
    assert saved["config"].pair_ends and not read_checkpoint(trained_ckpt)["config"].pair_ends
    assert "end sizes" in saved["grafted"]["pair_terms"]
    refitted = evaluate(load(out), iter_samples(val_dir), gt_boxes=True)
    assert refitted["ats"] == pytest.approx(summary["val_ats"])
    # refitted again, the model's own terms read the ends already: they are the ones to beat
    again = refit(out, iter_samples(shard_dir, 8), iter_samples(val_dir), tmp_path / "again.pt",
                  epochs=1, ends=True)  # fmt: skip
    assert again["start_val_ats"] == pytest.approx(summary["val_ats"])
    assert again["val_ats"] >= again["start_val_ats"]


def test_a_model_without_the_table_frame_branch_is_refused(tmp_path):
    cfg = model_config("tc-grcnn-sr", "tiny", geometry="heads", pair_shape=False,
                       pair_size=False, pair_family=False)  # fmt: skip
    save_checkpoint(
        tmp_path / "heads.pt", {"model_config": cfg.to_dict(), "model": TCGRCNN(cfg).state_dict()}
    )
    with pytest.raises(RefitError, match="geometry is 'heads'"):
        with_both_terms(read_checkpoint(tmp_path / "heads.pt"))
    with pytest.raises(RefitError, match="geometry is 'heads'"):  # nor is its record made
        record(TCGRCNN(cfg).eval(), [])


def test_cli_refit(trained_ckpt, shard_dir, val_dir, tmp_path, capsys):
    out = tmp_path / "refit.pt"
    args = ["refit", "--ckpt", str(trained_ckpt), "--shards", str(shard_dir), "--val",
            str(val_dir), "--out", str(out), "--samples", "8", "--epochs", "2",
            "--no-progress"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["train_samples"] == 8 and len(summary["val_ats_by_epoch"]) == 2
    assert "validation ATS (labels' boxes)" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # argparse names the value
        main([*args, "--epochs", "0"])
    assert "--epochs: 0 is not at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # before the record, not after it
        main([*args, "--keep-above", "1.5"])
    assert "--keep-above: 1.5 is not in [0, 1)" in capsys.readouterr().err
    assert main([*args, "--keep-above", "0.9"]) == 0
    assert json.loads(out.with_suffix(".json").read_text())["kept_by"] == "ATS-T(0.9)"
    assert "by its ATS-T(0.9)" in capsys.readouterr().out
    json_out = [*args[: args.index("--out") + 1], str(tmp_path / "refit.json"),
                *args[args.index("--out") + 2 :]]  # fmt: skip
    assert main(json_out) == 2
    assert "the summary goes beside it as .json" in capsys.readouterr().err
