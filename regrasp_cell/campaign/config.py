"""Configuration fields of the cells: a dataclass field per parameter, with its description.

The ROS adapter (`regrasp_cell.ros.params.declare_config`) declares each field as a ROS
parameter; plain modules (trial logic, tests) build the same dataclasses directly.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from regrasp_cell.campaign.runner import CampaignSettings, ShardSlice


def param(default: Any, description: str, *, runtime: bool = False) -> Any:
    """A config field that becomes a declared ROS parameter with this description; read-only
    unless `runtime` (then `ros2 param set` changes it while the node runs, see
    `regrasp_cell.ros.params`)."""
    metadata = {"description": description, "runtime": runtime}
    if isinstance(default, list):
        value = list(default)
        return dataclasses.field(default_factory=lambda: list(value), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


@dataclasses.dataclass(frozen=True)
class CampaignConfig:
    """The parameters every campaign runner has; a cell's config adds its own (and may give
    these other defaults by declaring them again)."""

    cell: str = param("cell", "cell name in events and status")
    campaign: str = param("campaign", "campaign name: folder under the recorder's bag root")
    seed: int = param(0, "campaign seed; trial k draws its randomness from seed + k")
    service_timeout_s: float = param(20.0, "longest wait for a service answer (node clock s)")
    recorder_timeout_s: float = param(30.0, "longest wait for the bag recorder (wall s)")
    leftover_timeout_s: float = param(
        5.0, "at start and resume: longest wait for a driver to end the commands a killed runner "
        "left running, after canceling them (node clock s)")
    max_consecutive_failures: int = param(20, "failed trials in a row that end the campaign")
    max_consecutive_faults: int = param(
        2, "trials in a row ended by a fault of the cell (its clock stopped, a driver or server "
        "gone) that end the campaign")
    clock_stall_s: float = param(
        3.0, "a wait on the cell clock (simulated under use_sim_time) that sees the clock stand "
        "still, or the server it waits for gone, this many wall seconds is a fault")
    command_retries: int = param(
        1, "a driver command answered as done that did not take effect (the gap did not "
        "change, the arm did not reach, the capture returned no points) is sent again this "
        "many times, then the trial ends as a fault")
    shards: int = param(1, "shards the campaign runs as (set by `cell --shards`): this runner "
                        "runs every shards-th trial id from `shard` on")
    shard: int = param(0, "this runner's shard, 0 <= shard < shards (set by `cell --shards`)")
    status_period_s: float = param(1.0, "CellStatus period (wall s)", runtime=True)
    show_progress: bool = param(True, "progress bar on stderr", runtime=True)
    exit_when_done: bool = param(True, "end the process when the campaign has ended")

    def __post_init__(self) -> None:
        for name in ("service_timeout_s", "recorder_timeout_s", "leftover_timeout_s",
                     "status_period_s", "clock_stall_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"parameter '{name}' must be > 0, got {getattr(self, name)}")
        for name in ("max_consecutive_failures", "max_consecutive_faults"):
            if getattr(self, name) < 1:
                raise ValueError(f"parameter '{name}' must be >= 1, got {getattr(self, name)}")
        ShardSlice(self.shard, self.shards)  # ValueError naming both
        if self.command_retries < 0:
            raise ValueError(f"parameter 'command_retries' must be >= 0, got "
                             f"{self.command_retries}")

    def campaign_settings(self) -> CampaignSettings:
        return CampaignSettings(self.cell, self.campaign, self.max_consecutive_failures,
                                self.show_progress, self.max_consecutive_faults,
                                ShardSlice(self.shard, self.shards))
