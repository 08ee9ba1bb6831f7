"""SE(3) grasp densities and grasp-and-drop trials, "Learning Grasp Affordance Densities"
(paper 001); no ROS imports.

Densities (`se3_density`, positions in mm), importance-weighted empirical densities
(`importance`), initial densities from visual edge cues (`visual_cues`), projections for the
figures (`projection`), the grasp-and-drop cell (`grasp_drop`: protocol, records, trials) and
the trial records read back from bags (`data`).  The report (`grasp_drop_report`) and the
quaternion helpers (`quaternion`) are imported by module.
"""

from grasp_density.data import TRIALS_TOPIC, TrialRow, read_trials, successful_grasps
from grasp_density.errors import GraspDensityError, NotFittedError
from grasp_density.grasp_drop import Counts, GraspPlanner, error_class
from grasp_density.grasp_drop.trials import grasp_drop_machine
from grasp_density.importance import effective_sample_size, empirical_density, importance_weights
from grasp_density.projection import integrated_along_axis, orientation_slice, position_marginal
from grasp_density.se3_density import SE3Density
from grasp_density.visual_cues import initial_density

__all__ = [
    "TRIALS_TOPIC",
    "Counts",
    "GraspDensityError",
    "GraspPlanner",
    "NotFittedError",
    "SE3Density",
    "TrialRow",
    "effective_sample_size",
    "empirical_density",
    "error_class",
    "grasp_drop_machine",
    "importance_weights",
    "initial_density",
    "integrated_along_axis",
    "orientation_slice",
    "position_marginal",
    "read_trials",
    "successful_grasps",
]
