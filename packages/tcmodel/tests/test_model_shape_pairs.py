"""The pairs' shape term: a pair's fitness read from the table-frame branch's shape vectors."""

from __future__ import annotations

import argparse

import pytest
import torch
from tcmodel.cli import model_overrides
from tcmodel.config import ConfigError, ModelConfig, model_config
from tcmodel.data import collate, encode
from tcmodel.model.pairs import enumerate_pairs, pair_rows
from tcmodel.model.shape_pairs import ShapePairs
from tcmodel.model.tcgrcnn import TCGRCNN


def test_a_pairs_shape_score_does_not_depend_on_the_order_of_its_parts():
    """Either part may take either role: listing the parts in another order gives each
    unordered pair the same logit; another tool gives other logits."""
    torch.manual_seed(0)
    scorer = ShapePairs(16, hidden=8)
    parts, tool = torch.randn(4, 16), torch.randn(1, 16)
    pairs, owner = enumerate_pairs([4])
    order = torch.tensor([2, 0, 3, 1])  # new position k holds old part order[k]
    with torch.no_grad():
        logits = scorer(parts, tool, pairs, owner, [4])
        again = scorer(parts[order], tool, pairs, owner, [4])
        other = scorer(parts, torch.randn(1, 16), pairs, owner, [4])
    old = {tuple(sorted(order[p].tolist())): float(x) for p, x in zip(pairs, again, strict=True)}
    for p, x in zip(pairs, logits, strict=True):
        assert old[tuple(p.tolist())] == pytest.approx(float(x), abs=1e-6)
    assert not torch.allclose(other, logits)


def test_the_score_summed_from_each_objects_projections_is_the_score_of_the_pairs_vectors():
    """The factorised first layer gives what the score gives on each pair's concatenated
    vectors, in both orders, and the same gradients to the weights."""
    torch.manual_seed(0)
    scorer = ShapePairs(7, hidden=16)
    counts = [3, 6, 4]
    parts, tool = torch.randn(sum(counts), 7), torch.randn(len(counts), 7)
    pairs, owner = enumerate_pairs(counts)
    a, b = scorer.part(parts)[pair_rows(pairs, owner, counts)].unbind(1)
    t = scorer.tool(tool)[owner]
    whole = torch.cat(
        [scorer.score(torch.cat([a, b, t], -1)), scorer.score(torch.cat([b, a, t], -1))], -1
    ).logsumexp(-1)
    factorised = scorer(parts, tool, pairs, owner, counts)
    torch.testing.assert_close(factorised, whole)
    weight = scorer.score[0].weight
    (grad_whole,) = torch.autograd.grad(whole.square().sum(), weight)
    (grad_factorised,) = torch.autograd.grad(factorised.square().sum(), weight)
    torch.testing.assert_close(grad_factorised, grad_whole)


def test_the_shape_term_needs_the_table_frame_branch():
    assert model_config("tc-grcnn-sr", "small").pair_shape
    with pytest.raises(ConfigError, match="pair_shape reads the table-frame branch"):
        model_config("tc-grcnn-sr", "small", geometry="crop")
    crop = model_config(
        "tc-grcnn-sr",
        "small",
        geometry="crop",
        pair_shape=False,
        pair_size=False,
        pair_family=False,
    )
    assert not crop.pair_shape
    old = model_config("tc-grcnn-sr", "small").to_dict()
    del old["pair_shape"]  # a checkpoint from before the term builds without it
    assert not ModelConfig.from_dict(old).pair_shape

    def flags(geometry, pair_shape=None, pair_size=None, pair_family=None, trunk_input=None):
        return model_overrides(
            argparse.Namespace(
                geometry=geometry,
                pair_shape=pair_shape,
                pair_size=pair_size,
                pair_family=pair_family,
                trunk_input=trunk_input,
            )
        )

    assert flags(None) == {}
    assert flags(None, trunk_input="median") == {"trunk_input": "median"}
    assert flags("crop") == {
        "geometry": "crop",
        "pair_shape": False,
        "pair_size": False,
        "pair_family": False,
    }
    assert flags(None, pair_family=True) == {"pair_family": True}
    assert flags("table", False) == {"geometry": "table", "pair_shape": False}
    assert flags(None, pair_size=False) == {"pair_size": False}
    with pytest.raises(ConfigError, match="pair_size reads the table-frame branch"):
        model_config("tc-grcnn-sr", "small", **flags("crop", pair_shape=False, pair_size=True))


def test_the_fitness_loss_trains_the_shape_vectors(generated_samples):
    """With the term the fitness loss reaches the table-frame branch's second look (what makes
    the shape vectors); without it the geometry branch gets nothing from the pair choice."""
    grads = {}
    for on in (True, False):
        torch.manual_seed(0)
        cfg = model_config("tc-grcnn-sr", "tiny", pair_shape=on)
        model = TCGRCNN(cfg)
        batch = collate(
            [
                encode(s, cfg.input_size, cfg.depth_scale, holes_on_table=cfg.holes_on_table)
                for s in generated_samples[:2]
            ]
        )
        out = model(batch.tool, batch.parts, targets=batch.targets, views=batch.views)
        out.losses["fitness"].backward()
        grad = model.geometry.part_net.features[0].weight.grad
        grads[on] = 0.0 if grad is None else float(grad.abs().sum())
    assert grads[True] > 0 and grads[False] == 0
