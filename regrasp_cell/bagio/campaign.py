"""A campaign folder: one rosbag2 bag per trial plus an append-only index.

Layout of `<root>/<campaign>/`:
- `trial_000042/`   the rosbag2 bag of trial 42 (metadata.yaml + trial_000042_0.mcap)
- `index.jsonl`     one JSON line per finished trial, appended and synced after its bag is closed
- `_incomplete/`    bags a crash or shutdown left unfinished, moved aside on restart

One bag per trial (rather than one per campaign) bounds what a crash can lose to the trial in
flight: a finished trial's MCAP summary and metadata.yaml are on disk before its index line is.
It also lets a reader fetch one trial by name without scanning the campaign.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import yaml

from regrasp_cell.bagio.boundary import campaign_folder, inside, validate_campaign_name
from regrasp_cell.bagio.errors import BagBoundaryError, BagWriteError
from regrasp_cell.bagio.values import TopicSpec
from regrasp_cell.bagio.writer import BagWriter, TimeBase

INDEX_FILE = "index.jsonl"
INCOMPLETE_DIR = "_incomplete"
_TRIAL_DIR = re.compile(r"^trial_(\d{6,})$")


def trial_bag_name(trial_id: int) -> str:
    return f"trial_{trial_id:06d}"


@dataclass(frozen=True)
class TrialIndexRecord:
    """One finished trial as the index keeps it; times in int nanoseconds (sim time)."""

    trial_id: int
    bag: str
    outcome: str
    message_count: int
    start_ns: int
    end_ns: int
    seed: int


def read_index(folder: Path | str) -> tuple[dict[int, TrialIndexRecord], list[str]]:
    """Index records by trial id, and a note for each line that could not be parsed.

    BagBoundaryError when the index file resolves outside the folder (a symlink)."""
    path = inside(folder, INDEX_FILE, "index")
    records: dict[int, TrialIndexRecord] = {}
    problems: list[str] = []
    if not path.exists():
        return records, problems
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = TrialIndexRecord(**json.loads(line))
        except (json.JSONDecodeError, TypeError) as error:
            problems.append(f"{path}:{number}: unreadable index line skipped ({error})")
            continue
        records[record.trial_id] = record
    return records, problems


def _finished_metadata(bag: Path) -> dict[str, str] | None:
    """custom_data of a bag whose metadata.yaml says the trial ended, else None."""
    try:
        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return None
    custom = info.get("custom_data") or {}
    return custom if "outcome" in custom else None


class CampaignRecorder:
    """Writes the trials of one campaign, resuming safely after a crash or kill.

    Opening recovers the folder: finished bags missing from the index (a crash between closing
    the bag and appending its line) are indexed; unfinished bags are moved to `_incomplete/`.
    A trial id already in the index is refused, so nothing is overwritten or duplicated.
    """

    def __init__(self, root: Path | str, campaign: str, time_base: TimeBase | None = None) -> None:
        self.campaign = validate_campaign_name(campaign)
        self.time_base = time_base
        self.folder = campaign_folder(root, campaign)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._index, self.notes = read_index(self.folder)
        self._open: dict[int, tuple[BagWriter, int, int]] = {}
        self._recover()

    @property
    def index(self) -> dict[int, TrialIndexRecord]:
        return dict(self._index)

    @property
    def next_trial_id(self) -> int:
        return max([*self._index, *self._open], default=-1) + 1

    @property
    def open_trials(self) -> list[int]:
        return sorted(self._open)

    def _recover(self) -> None:
        for bag in sorted(self.folder.iterdir()):
            match = _TRIAL_DIR.match(bag.name)
            if not match or not bag.is_dir():
                continue
            trial_id = int(match.group(1))
            if trial_id in self._index:
                continue
            try:
                inside(self.folder, bag.name, "trial folder")
            except BagBoundaryError as error:
                self.notes.append(f"{bag.name}: left alone: {error}")
                continue
            custom = _finished_metadata(bag)
            if custom is not None:
                record = TrialIndexRecord(
                    trial_id=trial_id,
                    bag=bag.name,
                    outcome=custom["outcome"],
                    message_count=int(custom.get("message_count", 0)),
                    start_ns=int(custom.get("start_ns", 0)),
                    end_ns=int(custom.get("end_ns", 0)),
                    seed=int(custom.get("seed", 0)),
                )
                self._append_index(record)
                self.notes.append(f"{bag.name}: finished but not indexed; indexed on restart")
            else:
                moved = self._move_aside(bag)
                self.notes.append(f"{bag.name}: unfinished; moved to {moved}")

    def _move_aside(self, bag: Path) -> Path:
        target_dir = inside(self.folder, INCOMPLETE_DIR, "folder")
        target_dir.mkdir(exist_ok=True)
        serial = 0
        while (target_dir / f"{bag.name}.{serial}").exists():
            serial += 1
        target = target_dir / f"{bag.name}.{serial}"
        shutil.move(str(bag), str(target))
        return target.relative_to(self.folder)

    def _append_index(self, record: TrialIndexRecord) -> None:
        with (self.folder / INDEX_FILE).open("a") as handle:
            handle.write(json.dumps(asdict(record)) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        self._index[record.trial_id] = record

    def begin_trial(self, trial_id: int, start_ns: int, seed: int = 0) -> None:
        """Open the bag of a new trial (several may be open while late messages arrive)."""
        if trial_id < 0:
            raise ValueError(f"trial_id must be >= 0, got {trial_id}")
        if trial_id in self._index or trial_id in self._open:
            raise BagWriteError(f"trial {trial_id} of {self.campaign} is already recorded")
        bag = BagWriter(self.folder / trial_bag_name(trial_id), self.time_base)
        self._open[trial_id] = (bag, int(start_ns), int(seed))

    def write(
        self, trial_id: int, spec: TopicSpec, log_time_ns: int, cdr: bytes | memoryview
    ) -> None:
        """Record a message into an open trial."""
        if trial_id not in self._open:
            raise BagWriteError(f"trial {trial_id} of {self.campaign} is not open")
        bag = self._open[trial_id][0]
        bag.add_topic(spec)
        bag.write(spec.topic, log_time_ns, cdr)

    def end_trial(self, trial_id: int, outcome: str, end_ns: int) -> TrialIndexRecord:
        """Close an open trial's bag, then append its index line."""
        if trial_id not in self._open:
            raise BagWriteError(f"trial {trial_id} of {self.campaign} is not open")
        bag, start_ns, seed = self._open.pop(trial_id)
        record = TrialIndexRecord(
            trial_id=trial_id,
            bag=bag.path.name,
            outcome=outcome,
            message_count=bag.message_count,
            start_ns=start_ns,
            end_ns=int(end_ns),
            seed=seed,
        )
        custom = {k: str(v) for k, v in asdict(record).items() if k != "bag"}
        bag.close(custom_data={**custom, "campaign": self.campaign})
        self._append_index(record)
        return record

    def abort_trial(self, trial_id: int) -> None:
        """Close an open trial's bag unfinished and move it to `_incomplete/`."""
        if trial_id not in self._open:
            return
        bag = self._open.pop(trial_id)[0]
        bag.close()
        moved = self._move_aside(bag.path)
        self.notes.append(f"{bag.path.name}: aborted; moved to {moved}")

    def close(self) -> None:
        """Move every unfinished trial aside."""
        for trial_id in list(self._open):
            self.abort_trial(trial_id)
