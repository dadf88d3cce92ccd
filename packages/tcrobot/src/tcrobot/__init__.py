"""tcrobot: from a tool-construction prediction to a robot's plan, and its simulated execution.

Planning one sample: `make_plan(oracle(sample), sample.parts_depth, sample.camera)` (or a
model's prediction in place of the oracle); `plan.to_dict()` is the plan JSON, pick and place
poses in the world frame. docs/robot.md shows the rest.
"""

from .grasp import Gripper
from .inputs import InputError, load_camera, load_depth
from .perception import PerceptionError
from .plan import Plan, PlannedPart, make_plan
from .prediction import Prediction, PredictionError, from_tcmodel, load_model, oracle
from .version import __version__

__all__ = [
    "Gripper",
    "InputError",
    "PerceptionError",
    "Plan",
    "PlannedPart",
    "Prediction",
    "PredictionError",
    "__version__",
    "from_tcmodel",
    "load_camera",
    "load_depth",
    "load_model",
    "make_plan",
    "oracle",
]
