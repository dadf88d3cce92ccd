"""Can a fitted chooser pick the building combination of second guesses? A conditional logit
over each sample's combinations (hypotheses.py's output), fitted on one set and scored on
another, from the built tool's match with the reference (over all heights and at each) and the
two parts' class log-probabilities.

    .venv/bin/python bench/geometry/hypotheses.py --ckpt C --shards /work/runs/val2 --limit 400 \
        --out val2.json   # and the same on the test shards -> test.json
    .venv/bin/python bench/geometry/choose.py --fit val2.json --score test.json

The fit maximises, per sample with any building combination, the chooser's probability of the
building ones (all of them together); the score is how many samples its top combination builds,
beside the top classes' and the best combination's.
"""

from __future__ import annotations

import argparse
import json

import torch
from two_stage import right_ones_nll

FEATURES = {
    "logp": lambda c: c["logp_parts"],
    "match": lambda c: [c["match"]],
    "levels": lambda c: c["match_levels"],
}


def load(path: str, features: list[str]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Per sample: its combinations' features (k*k, F) and whether each builds (k*k,)."""
    with open(path) as f:
        rows = json.load(f)["rows"]
    X = [
        torch.tensor([[v for f in features for v in FEATURES[f](c)] for c in r["combinations"]])
        for r in rows
    ]
    y = [torch.tensor([c["built"] for c in r["combinations"]]) for r in rows]
    return X, y


def fit(X: list[torch.Tensor], y: list[torch.Tensor], l2: float = 1e-3) -> torch.nn.Module:
    """A linear score over standardised features, fitted by L-BFGS."""
    keep = [i for i in range(len(X)) if y[i].any()]
    Xs, ys = torch.stack([X[i] for i in keep]), torch.stack([y[i] for i in keep])
    flat = Xs.reshape(-1, Xs.shape[-1])
    score = torch.nn.Linear(Xs.shape[-1], 1, bias=False)
    torch.nn.init.zeros_(score.weight)
    mean, std = flat.mean(0), flat.std(0) + 1e-6
    opt = torch.optim.LBFGS(score.parameters(), max_iter=500)

    def loss() -> torch.Tensor:
        opt.zero_grad()
        s = score((Xs - mean) / std).squeeze(-1)
        value = right_ones_nll(s, ys) + l2 * score.weight.square().sum()
        value.backward()
        return value

    opt.step(loss)
    return torch.nn.Sequential(Standardise(mean, std), score)


class Standardise(torch.nn.Module):
    """The fit's feature scaling, kept with its weights."""

    def __init__(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        super().__init__()
        self.mean, self.std = mean, std

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


def builds(X: list[torch.Tensor], y: list[torch.Tensor], chooser: torch.nn.Module) -> list[bool]:
    with torch.no_grad():
        return [bool(t[int(chooser(x).squeeze(-1).argmax())]) for x, t in zip(X, y, strict=True)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fit", required=True, help="hypotheses.py output to fit on")
    ap.add_argument("--score", required=True, help="hypotheses.py output to score")
    a = ap.parse_args()
    _, y = load(a.score, ["match"])
    top = [bool(t[0]) for t in y]
    print(f"{a.score}: {len(y)} samples, the top classes build {sum(top)}, some combination "
          f"{sum(bool(t.any()) for t in y)}")  # fmt: skip
    for features in (["logp"], ["match"], ["match", "logp"], ["match", "levels", "logp"]):
        chooser = fit(*load(a.fit, features))
        chosen = builds(*load(a.score, features), chooser)
        wins = sum(c and not t for c, t in zip(chosen, top, strict=True))
        losses = sum(t and not c for c, t in zip(chosen, top, strict=True))
        print(
            f"{' + '.join(features):22s} builds {sum(chosen)} ({wins} more, {losses} fewer "
            "than the top classes)"
        )


if __name__ == "__main__":
    main()
