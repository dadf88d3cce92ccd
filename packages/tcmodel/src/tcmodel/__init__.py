"""tcmodel: TC-GRCNN and its ablations, trained from tcgen shards.

import tcmodel
model = tcmodel.load("run/last.pt")
result = model.predict(tool_depth, parts_depth, camera)   # boxes, ranked pairs, geometry
result.to_dict()["pairs"][0]                               # the best pair
"""

from .config import PRESETS, VARIANTS, ModelConfig, model_config
from .data import DataError, ShardDataset
from .evaluate import evaluate
from .model import TCGRCNN
from .predict import Predictor, Result, load
from .shipped import default_checkpoint
from .version import __version__

__all__ = [
    "PRESETS",
    "TCGRCNN",
    "VARIANTS",
    "DataError",
    "ModelConfig",
    "Predictor",
    "Result",
    "ShardDataset",
    "__version__",
    "default_checkpoint",
    "evaluate",
    "load",
    "model_config",
]
