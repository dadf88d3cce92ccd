"""The checkpoint this repository ships (docs/results.md): what `tcrobot plan` and `make demo`
use when no checkpoint is named.

It lives in the repository, not in the wheel, under `datasets/checkpoints/`; it is found from
the working directory or from this package's own location (an editable install), or named by
`TCMODEL_CHECKPOINT`.
"""

from __future__ import annotations

import os
from pathlib import Path

from .checkpoint import CheckpointError

SHIPPED = Path("datasets/checkpoints/default/model.pt")
ENV = "TCMODEL_CHECKPOINT"


def default_checkpoint() -> Path:
    """$TCMODEL_CHECKPOINT if set, else the shipped checkpoint of the repository we are in."""
    named = os.environ.get(ENV)
    if named:
        path = Path(named)
        if not path.is_file():
            raise CheckpointError(f"{ENV}={named}: no such checkpoint")
        return path
    for root in (Path.cwd(), *Path(__file__).resolve().parents):
        if (root / SHIPPED).is_file():
            return root / SHIPPED
    raise CheckpointError(
        f"no checkpoint given and none shipped here ({SHIPPED} not found from {Path.cwd()}); "
        f"name one with --ckpt FILE or {ENV}"
    )
