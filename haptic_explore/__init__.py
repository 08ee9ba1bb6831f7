"""Haptic Bayesian exploration of grasp stability (paper 003, no rclpy).

Section 3.1 object detection (`detect_object`, `plan_approach`), 3.2 the grasp metric
(`force_wrench_space_volume`: Q_v; `contact_wrenches`, `GraspWrenchSpace`), the explorers
(`make_explorer`: grid, BO, unscented BO) and their `RunStore`, 4.2/5 the stability test
(`classify_lift`, `summarize`). The protocol's trials (`haptic_explore.trials`) and report
(`haptic_explore.report`) are imported by module path.
"""

from .detection import ObjectDetection, detect_object, plan_approach
from .errors import HapticExploreError, NotFittedError
from .explorer import BayesOpt, Explorer, RunStore, UniformGrid, UnscentedBayesOpt, make_explorer
from .stability import LiftOutcome, StabilitySummary, classify_lift, summarize
from .wrench_space import GraspWrenchSpace, contact_wrenches, force_wrench_space_volume

__all__ = [
    "BayesOpt",
    "Explorer",
    "GraspWrenchSpace",
    "HapticExploreError",
    "LiftOutcome",
    "NotFittedError",
    "ObjectDetection",
    "RunStore",
    "StabilitySummary",
    "UniformGrid",
    "UnscentedBayesOpt",
    "classify_lift",
    "contact_wrenches",
    "detect_object",
    "force_wrench_space_volume",
    "make_explorer",
    "plan_approach",
    "summarize",
]
