"""The TC-GRCNN model: trunk, RPN, RoIs, pair features, GGNN and heads (the paper's Fig. 3)."""

from .tcgrcnn import TCGRCNN, TCOutput

__all__ = ["TCGRCNN", "TCOutput"]
