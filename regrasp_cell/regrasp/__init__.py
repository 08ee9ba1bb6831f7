"""regrasp_cell/regrasp: models and evaluation math of paper 000 (no ROS imports)."""

from .classifier import KDEBayesClassifier
from .conditional import ConditionalKDE
from .errors import FitError, NotFittedError, RegraspModelError
from .geometric import GeometricModel
from .kernels import RHO_MM, Coord, KernelGroup, action_group, platform_pose_group, state_group
from .model_io import load_model, save_model

__all__ = [
    "RHO_MM",
    "ConditionalKDE",
    "Coord",
    "FitError",
    "GeometricModel",
    "KDEBayesClassifier",
    "KernelGroup",
    "NotFittedError",
    "RegraspModelError",
    "action_group",
    "load_model",
    "platform_pose_group",
    "save_model",
    "state_group",
]
