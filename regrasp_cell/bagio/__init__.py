"""Recording and replay of rosbag2 bags with MCAP storage, without rclpy.

Front doors:
- `BagWriter`: one rosbag2 directory (metadata.yaml version 9 + one MCAP file).
- `CampaignRecorder`: a campaign folder holding one bag per trial and an append-only index, so a
  crash loses at most the trial in flight and a restart neither overwrites nor duplicates trials.
- `read_bag`, `read_campaign`: typed messages and trial records for offline fitting; corrupt or
  truncated bags are reported and skipped.
- `RunnerGate`: which trial events a recorder accepts (those of the one runner it records).
- `campaign_index`: the indexed trials of a campaign, plain or run as shards (`cell --shards`),
  as one campaign; every reader goes through it.
- `campaign_folder`: the one way to join a bag root and a campaign name; it refuses names that
  are not plain folder names and folders (symlinks) that resolve outside the root.
"""

from regrasp_cell.bagio.boundary import campaign_folder
from regrasp_cell.bagio.campaign import (
    CampaignRecorder,
    TrialIndexRecord,
    campaign_index,
    read_index,
    shard_folders,
)
from regrasp_cell.bagio.errors import (
    BagBoundaryError,
    BagError,
    BagReadError,
    BagStorageError,
    BagWriteError,
)
from regrasp_cell.bagio.reader import (
    BagMessage,
    CampaignRead,
    TrialRecord,
    read_bag,
    read_campaign,
    skipped_note,
)
from regrasp_cell.bagio.runner_gate import Admission, RunnerGate
from regrasp_cell.bagio.typestore import cell_typestore, message_definition
from regrasp_cell.bagio.values import QosSpec, TopicSpec
from regrasp_cell.bagio.writer import BagWriter

__all__ = [
    "Admission",
    "BagBoundaryError",
    "BagError",
    "BagMessage",
    "BagReadError",
    "BagStorageError",
    "BagWriteError",
    "BagWriter",
    "CampaignRead",
    "CampaignRecorder",
    "QosSpec",
    "RunnerGate",
    "TopicSpec",
    "TrialIndexRecord",
    "TrialRecord",
    "campaign_folder",
    "campaign_index",
    "cell_typestore",
    "message_definition",
    "read_bag",
    "read_campaign",
    "read_index",
    "shard_folders",
    "skipped_note",
]
