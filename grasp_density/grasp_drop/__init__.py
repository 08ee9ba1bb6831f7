"""The grasp-and-drop cell of paper 001 (section 5), no ROS imports.

`records` (outcomes, error classes, modes, the trial record), `protocol` (error accounting,
eq. 17/18, the protocol's phases and resume replay, the planner's collision check, step iii and
where the next trial starts) and `trials` (the state machine and its handlers over the cell's
ports, run by `regrasp_cell.campaign.CampaignRunner`; imported by module). Users write
`from grasp_density import grasp_drop as gd`.
"""

from grasp_density.grasp_drop.protocol import (
    Choice,
    Counts,
    GraspPlanner,
    Phase,
    PlanCheck,
    Position,
    Start,
    choose_grasp,
    count,
    drop_pose,
    error_class,
    in_workspace,
    locate,
    next_start,
    object_frame,
    protocol,
)
from grasp_density.grasp_drop.records import (
    ERROR_CLASS,
    MODES,
    OUTCOMES,
    ErrorClass,
    GraspDropTrialRecord,
    Mode,
    Outcome,
)

__all__ = [
    "ERROR_CLASS",
    "MODES",
    "OUTCOMES",
    "Choice",
    "Counts",
    "ErrorClass",
    "GraspDropTrialRecord",
    "GraspPlanner",
    "Mode",
    "Outcome",
    "Phase",
    "PlanCheck",
    "Position",
    "Start",
    "choose_grasp",
    "count",
    "drop_pose",
    "error_class",
    "in_workspace",
    "locate",
    "next_start",
    "object_frame",
    "protocol",
]
