"""The TC-GRCNN model: trunk, RPN, RoIs, pair features, GGNN and heads (the paper's Fig. 3)."""

from .output import TCOutput
from .tcgrcnn import TCGRCNN

__all__ = ["TCGRCNN", "TCOutput"]
