"""regrasp_cell/campaign: the one campaign engine under every cell (no ROS imports).

`CampaignRunner` runs a cell's `TrialLogic` (its state machine and handlers over the ports of
`ports`) as a campaign; `StepFailed` is the failure of a step; `param` declares a config field.
"""

from .config import param
from .errors import FAULT_OUTCOME, Fault, StepFailed
from .ports import (
    Arm,
    Cameras,
    CampaignLog,
    CampaignStatus,
    Capture,
    Clock,
    EstimateFailure,
    EstimateQuery,
    EventKind,
    Gripper,
    GripperAction,
    GripperCode,
    GripperReading,
    GripperRequest,
    GripperResult,
    MoveCode,
    MoveRequest,
    MoveResult,
    PoseEstimate,
    PoseEstimator,
    TrialEvent,
    World,
)
from .runner import (
    CampaignResult,
    CampaignRunner,
    CampaignSettings,
    Handler,
    Roles,
    Trial,
    TrialLogic,
)

__all__ = [
    "FAULT_OUTCOME",
    "Arm",
    "Cameras",
    "CampaignLog",
    "CampaignResult",
    "CampaignRunner",
    "CampaignSettings",
    "CampaignStatus",
    "Capture",
    "Clock",
    "EstimateFailure",
    "EstimateQuery",
    "EventKind",
    "Fault",
    "Gripper",
    "GripperAction",
    "GripperCode",
    "GripperReading",
    "GripperRequest",
    "GripperResult",
    "Handler",
    "MoveCode",
    "MoveRequest",
    "MoveResult",
    "PoseEstimate",
    "PoseEstimator",
    "Roles",
    "StepFailed",
    "Trial",
    "TrialEvent",
    "TrialLogic",
    "World",
    "param",
]
