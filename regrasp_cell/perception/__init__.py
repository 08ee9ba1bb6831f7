"""regrasp_cell/perception: point-cloud pose estimation of the cell's objects (issue 3).

Core module (no ROS): support-plane removal, DBSCAN clustering, global initialization and
point-to-plane ICP against an object model, symmetry handling and the regrasp state of
paper 000. The pose_estimator node wraps PoseEstimator.
"""

from .cloud import Box, finite_points, voxel_downsample
from .errors import EstimationFailedError, FailureReason, PerceptionError
from .estimator import PoseEstimate, PoseEstimator, PoseEstimatorConfig
from .model import ObjectModel
from .state import RegraspState, fold_theta, regrasp_state
from .symmetry import SymmetryGroup, canonicalize_pose, rotation_angle_rad

__all__ = [
    "Box",
    "EstimationFailedError",
    "FailureReason",
    "ObjectModel",
    "PerceptionError",
    "PoseEstimate",
    "PoseEstimator",
    "PoseEstimatorConfig",
    "RegraspState",
    "SymmetryGroup",
    "canonicalize_pose",
    "finite_points",
    "fold_theta",
    "regrasp_state",
    "rotation_angle_rad",
    "voxel_downsample",
]
