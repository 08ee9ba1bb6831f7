"""Box-decomposition expert grasping, "Grasp It Like a Pro" (paper 002); no ROS imports.

The method: MVBB decomposition of the object cloud (`mvbb`), Algorithm 2 box sorting
(`sorting`), the 48 candidate grasps of a box (`candidates`), the Sec. II-B decision tree
learned from demonstrations (`expert_tree`, `demonstrations`) and Algorithms 1 and 3 as one
planner (`planner`); the hand's collision volume is shared (`regrasp_cell.geometry`).  The
Sec. III scripted demonstrator (`sim_demonstrator`), the Sec. IV evaluation helpers
(`evaluation`) and the command-line tools (`cli`, `demo_bags`, `report`) are imported by module.
"""

from box_grasping.candidates import CandidateSet, CenteredPredictor, PosePredictor, candidate_grasps
from box_grasping.demonstrations import (
    Demonstration,
    DemoSpec,
    load_demonstrations,
    protocol,
    save_demonstrations,
    synthetic_demonstrations,
)
from box_grasping.errors import BoxGraspingError, CloudError, NotFittedError
from box_grasping.expert_tree import ExpertTree, holdout_mse
from box_grasping.mvbb import Box, SplitRule, decompose, fit_box
from box_grasping.planner import (
    PlannerConfig,
    PlanResult,
    RankedGrasp,
    plan_grasp,
    plan_grasp_steps,
)
from box_grasping.sorting import BoxRanking, sort_boxes

__all__ = [
    "Box",
    "BoxGraspingError",
    "BoxRanking",
    "CandidateSet",
    "CenteredPredictor",
    "CloudError",
    "DemoSpec",
    "Demonstration",
    "ExpertTree",
    "NotFittedError",
    "PlanResult",
    "PlannerConfig",
    "PosePredictor",
    "RankedGrasp",
    "SplitRule",
    "candidate_grasps",
    "decompose",
    "fit_box",
    "holdout_mse",
    "load_demonstrations",
    "plan_grasp",
    "plan_grasp_steps",
    "protocol",
    "save_demonstrations",
    "sort_boxes",
    "synthetic_demonstrations",
]
