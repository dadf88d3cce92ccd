"""The pairs' family term: each object's tool family learned from the labels, and a pair's
fitness from whether its parts are of the tool's family."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tcgen.tools import FAMILIES
from tcgen.tools.combination import PRIMITIVES
from tcmodel.config import FAMILY_NAMES, ConfigError, ModelConfig, model_config
from tcmodel.data import collate, encode
from tcmodel.model.families import UNKNOWN, FamilyPairs, family_loss, same_family
from tcmodel.model.pairs import enumerate_pairs
from tcmodel.model.targets import with_false_parts
from tcmodel.model.tcgrcnn import TCGRCNN
from tcmodel.predict import Predictor
from tcmodel.synthetic import make_sample


def test_the_models_families_are_tcgens():
    assert (*sorted(FAMILIES), *sorted(PRIMITIVES)) == FAMILY_NAMES
    cfg = model_config("tc-grcnn-sr", "small")
    assert cfg.families == FAMILY_NAMES and cfg.pair_family  # on for new models


def test_each_object_is_labelled_with_its_family_in_the_order_the_model_reads_it(
    generated_samples,
):
    """Parts listed in a random order carry their own families; a family the model does not
    know (the synthetic blocks') is UNKNOWN, and so is a false detection added as a part."""
    s = next(x for x in generated_samples if len({p.family for p in x.parts}) > 1)
    target = encode(s, (160, 120), 0.05, rng=np.random.default_rng(3), shuffle_parts=True)["target"]
    boxes = [tuple(int(v) for v in b) for b in target["part_boxes"].tolist()]
    by_box = {tuple(p.box): p.family for p in s.parts}
    want = [FAMILY_NAMES.index(by_box[b]) for b in boxes]
    assert target["part_families"].tolist() == want
    assert int(target["tool_family"]) == FAMILY_NAMES.index(s.tool.family)

    blocks = encode(make_sample(0, 0), (160, 120), 0.05)["target"]
    assert set(blocks["part_families"].tolist()) == {UNKNOWN}
    grown = with_false_parts(target, torch.tensor([[0.0, 0.0, 5.0, 5.0]]))
    assert grown["part_families"].tolist() == [*want, UNKNOWN]


def test_a_part_of_the_tools_family_scores_higher_and_the_pair_loss_only_sets_the_weight():
    part_logits = torch.tensor([[5.0, 0, 0], [5.0, 0, 0], [0, 0, 5.0]])  # families 0, 0, 2
    tool_logits = torch.tensor([[9.0, 0, 0]])  # family 0
    same = same_family(part_logits, tool_logits, [3])
    assert same[0] > 0.9 and same[2] < 0.05

    torch.manual_seed(0)
    term = FamilyPairs(dim=8, sizes=2, families=3)
    pairs, owner = enumerate_pairs([3])
    objects = (torch.randn(3, 8), torch.randn(3, 2), torch.randn(1, 8), torch.randn(1, 2))
    logits, part_logits, tool_logits = term(*objects, pairs, owner, [3])
    assert part_logits.shape == (3, 3) and tool_logits.shape == (1, 3)
    log_same = same_family(part_logits, tool_logits, [3]).log()
    expected = term.weight * log_same[pairs].sum(1)
    assert torch.allclose(logits, expected)
    logits.sum().backward()  # the pair loss reaches the weight, not the classifiers
    assert term.weight.grad is not None and float(term.weight.grad.abs()) > 0
    assert all(p.grad is None for p in term.parameters() if p is not term.weight)

    labels = torch.tensor([0, UNKNOWN, 2])
    loss = family_loss(part_logits.detach(), labels)
    assert float(loss) == pytest.approx(
        float(torch.nn.functional.cross_entropy(part_logits.detach()[[0, 2]], labels[[0, 2]]))
    )
    assert float(family_loss(part_logits.detach(), torch.full((3,), UNKNOWN))) == 0.0


def test_the_family_loss_trains_the_classifiers(generated_samples):
    """With the term the model's losses hold the family loss, and a few steps on it halve it
    (the last five steps' mean: the boxes are jittered anew each step, so one step's loss moves
    by a third)."""
    torch.manual_seed(0)
    cfg = model_config("tc-grcnn-sr", "tiny", pair_family=True)
    model = TCGRCNN(cfg)
    batch = collate(
        [
            encode(s, cfg.input_size, cfg.depth_scale, holes_on_table=cfg.holes_on_table)
            for s in generated_samples[:4]
        ]
    )
    opt = torch.optim.Adam(model.pair_family.parameters(), lr=3e-3)
    losses = []
    for _ in range(30):
        out = model(batch.tool, batch.parts, targets=batch.targets, views=batch.views)
        loss = out.losses["family"]
        losses.append(loss.item())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert sum(losses[-5:]) / 5 < 0.5 * losses[0]


def test_the_family_term_needs_the_table_frame_branch_and_is_off_in_older_checkpoints():
    with pytest.raises(ConfigError, match="pair_family reads the table-frame branch"):
        model_config(
            "tc-grcnn-sr", "small", geometry="crop", pair_shape=False, pair_size=False,
            pair_family=True,
        )  # fmt: skip
    old = model_config("tc-grcnn-sr", "small", pair_family=True).to_dict()
    assert ModelConfig.from_dict(old).families == FAMILY_NAMES
    del old["pair_family"]
    assert not ModelConfig.from_dict(old).pair_family


def test_a_prediction_names_each_objects_likeliest_family(generated_samples):
    """With the term `predict`'s JSON gives the tool and every part a family and its
    probability; without it, none."""
    s = generated_samples[0]
    boxes = (s.tool.box, [p.box for p in s.parts])
    for on in (True, False):
        torch.manual_seed(0)
        cfg = model_config("tc-grcnn-sr", "tiny", pair_family=on)
        out = Predictor(TCGRCNN(cfg), cfg).predict(s.tool_depth, s.parts_depth, s.camera, boxes)
        listed = out.to_dict()
        objects = [listed["tool"], *listed["parts"]]
        assert len(listed["parts"]) == len(s.parts)
        if on:
            assert all(o["family"] in FAMILY_NAMES and 0 < o["family_p"] <= 1 for o in objects)
        else:
            assert not any("family" in o for o in objects)
