"""tcgen: labelled tool-construction samples and the MCAP shards that hold them."""

from .config import GeneratorConfig
from .sample import Camera, PairLabel, PartLabel, Pose, Sample, ToolLabel
from .version import __version__

__all__ = [
    "Camera",
    "GeneratorConfig",
    "PairLabel",
    "PartLabel",
    "Pose",
    "Sample",
    "ToolLabel",
    "__version__",
]
