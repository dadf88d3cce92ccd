"""A whole model without its pairs' size and family terms, so that `pair_probe.py cache` records
its fitness head's logits alone and `pair_probe.py fit --probe size+family --save` can fit the
two terms anew beside them (a run trained with them from the start underfits them):

    .venv/bin/python bench/pairs/strip_terms.py --ckpt RUN/last.pt --out stripped.pt
"""

from __future__ import annotations

import argparse
import dataclasses

from tcmodel.checkpoint import read_checkpoint, save_with_record
from tcmodel.model import TCGRCNN

TERMS = ("pair_size", "pair_family")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ckpt", required=True, help="a whole model's checkpoint")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    saved = read_checkpoint(a.ckpt)
    if not any(getattr(saved["config"], t) for t in TERMS):
        raise SystemExit(f"{a.ckpt} has neither term: nothing to strip")
    saved["config"] = dataclasses.replace(saved["config"], **dict.fromkeys(TERMS, False))
    saved["model_config"] = saved["config"].to_dict()
    kept = {
        k: v for k, v in saved["model"].items() if not k.startswith(tuple(f"{t}." for t in TERMS))
    }
    model = TCGRCNN(saved["config"])
    model.load_state_dict(kept)  # strict: everything else is the run's
    save_with_record(
        a.out, saved, model, "stripped", f"{a.ckpt} without its pairs' size and family terms"
    )
    print(f"{a.out}: {len(saved['model']) - len(kept)} tensors of the two terms dropped")


if __name__ == "__main__":
    main()
