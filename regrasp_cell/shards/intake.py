"""The head's side of a sharded campaign: the trial bags the shards send, and their states.

Shards on machines without the head's filesystem send each trial's bag once it is finished and
indexed where it was recorded; `TrialIntake` writes it into the shard's folder under the head's
campaign folder (`CampaignRecorder.import_trial`: synced, renamed into place, then indexed), so
a resent bag is not written twice and a cut-short one is never indexed. It also keeps what each
shard last said about itself, for the campaign's progress bar.
"""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass
from pathlib import Path

from regrasp_cell.bagio.campaign import CampaignRecorder, TrialIndexRecord
from regrasp_cell.shards.plan import ShardPlan


class ShardState(enum.StrEnum):
    WAITING = "waiting"  # not started by Ray yet
    RUNNING = "running"
    RESTARTING = "restarting"  # its cell ended by a signal: started again
    DONE = "done"  # its cell ended its part of the campaign
    FAILED = "failed"  # its cell ended the campaign incomplete (faults, failures, bad config)


@dataclass(frozen=True)
class ShardReport:
    """What a shard last said: its state, on which Ray node, how often its cell was started."""

    shard: int
    state: ShardState
    node_id: str = ""
    starts: int = 0
    detail: str = ""


class TrialIntake:
    """Writes the bags the shards of one campaign send into `campaign_folder/shard_KK`."""

    def __init__(self, campaign_folder: Path | str, plan: ShardPlan) -> None:
        self.folder = Path(campaign_folder)
        self.plan = plan
        self._recorders: dict[int, CampaignRecorder] = {}
        self._reports = {e.shard: ShardReport(e.shard, ShardState.WAITING) for e in plan.shards}

    def _recorder(self, shard: int) -> CampaignRecorder:
        if shard not in self._recorders:
            entry = self.plan.shards[shard]
            self._recorders[shard] = CampaignRecorder(self.folder, entry.folder)
        return self._recorders[shard]

    def indexed(self, shard: int) -> list[dict]:
        """The index records the head holds for `shard` (as dicts: they cross Ray)."""
        return [asdict(r) for r in self._recorder(shard).index.values()]

    def put(self, shard: int, record: dict, files: dict[str, bytes]) -> bool:
        """Add one finished trial of `shard`; False when the head holds it already."""
        return self._recorder(shard).import_trial(TrialIndexRecord(**record), files)

    def started(self, shard: int, node_id: str) -> None:
        """A cell of `shard` starts on Ray node `node_id` (again, after a restart)."""
        last = self._reports[shard]
        state = ShardState.RESTARTING if last.starts else ShardState.RUNNING
        self._reports[shard] = ShardReport(shard, state, node_id, last.starts + 1)

    def ended(self, shard: int, state: ShardState, detail: str = "") -> None:
        last = self._reports[shard]
        self._reports[shard] = ShardReport(shard, state, last.node_id, last.starts, detail)

    def reports(self) -> list[ShardReport]:
        return [self._reports[k] for k in sorted(self._reports)]
