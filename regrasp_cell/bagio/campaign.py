"""A campaign folder: one rosbag2 bag per trial plus an append-only index.

Layout of `<root>/<campaign>/`:
- `trial_000042/`   the rosbag2 bag of trial 42 (metadata.yaml + trial_000042_0.mcap)
- `index.jsonl`     one JSON line per finished trial, appended and synced after its bag is closed
- `_incomplete/`    bags a crash or shutdown left unfinished, moved aside on restart

A sharded campaign (`cell --shards`) is a folder of shard campaigns instead: `shards.json` (the
plan: shard folders, seed, trial ids of each) and one such folder per shard
(`<campaign>.shard_00/`, ...). `campaign_index` reads both layouts as one campaign, so every
reader sees a sharded campaign as it would an unsharded one; trial ids are unique across shards.

One bag per trial (rather than one per campaign) bounds what a crash can lose to the trial in
flight: a finished trial's MCAP summary and metadata.yaml are on disk before its index line is.
It also lets a reader fetch one trial by name without scanning the campaign.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import yaml

from regrasp_cell.bagio.boundary import campaign_folder, inside, validate_campaign_name
from regrasp_cell.bagio.errors import BagBoundaryError, BagReadError, BagWriteError
from regrasp_cell.bagio.values import TopicSpec
from regrasp_cell.bagio.writer import BagWriter, TimeBase, fsync_folder

INDEX_FILE = "index.jsonl"
INCOMPLETE_DIR = "_incomplete"
INCOMING_DIR = "_incoming"
SHARDS_FILE = "shards.json"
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


def _fsync_dir(path: Path) -> None:
    """Make a rename into `path` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def shard_folders(folder: Path | str) -> list[Path] | None:
    """The shard folders of a sharded campaign (from its `shards.json`), None for a plain one.

    BagReadError for an unreadable plan; BagBoundaryError for a shard folder outside it."""
    path = inside(folder, SHARDS_FILE, "shard plan")
    if not path.exists():
        return None
    try:
        names = [str(shard["folder"]) for shard in json.loads(path.read_text())["shards"]]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as error:
        raise BagReadError(f"{path}: unreadable shard plan ({error})") from error
    return [inside(folder, name, "shard folder") for name in names]


IndexedTrials = dict[int, tuple[Path, TrialIndexRecord]]
"""Trial id -> (the folder its bag is in, its index record)."""


def campaign_index(folder: Path | str) -> tuple[IndexedTrials, list[str]]:
    """Every indexed trial of a campaign, plain or sharded, with the folder its bag is in (its
    `bag` is a name inside that folder), and a note for each line that could not be used."""
    shards = shard_folders(folder)
    trials: IndexedTrials = {}
    problems: list[str] = []
    for shard in shards if shards is not None else [Path(folder)]:
        if not shard.is_dir():
            continue  # a shard that has recorded nothing yet
        records, notes = read_index(shard)
        problems += notes
        for trial_id, record in records.items():
            if trial_id in trials:
                problems.append(f"{shard}: trial {trial_id} is also in "
                                f"{trials[trial_id][0]}; the second copy is skipped")
                continue
            trials[trial_id] = (shard, record)
    return trials, problems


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
        if (self.folder / SHARDS_FILE).exists():
            raise BagWriteError(f"campaign {campaign} was run as shards (see "
                                f"{self.folder / SHARDS_FILE}): resume it with `cell --shards`")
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

    def import_trial(self, record: TrialIndexRecord, files: dict[str, bytes]) -> bool:
        """Add a trial recorded elsewhere (a shard on another machine): its bag's files are
        written under `_incoming/`, synced and renamed into place, then indexed; False when the
        trial is already indexed (a resend), and nothing is written."""
        if record.trial_id in self._index:
            return False
        if record.trial_id in self._open:
            raise BagWriteError(f"trial {record.trial_id} of {self.campaign} is being recorded")
        name = trial_bag_name(record.trial_id)
        staging = inside(self.folder, INCOMING_DIR, "folder") / name
        if staging.exists():
            shutil.rmtree(staging)
        staging.mkdir(parents=True)
        for file_name, data in files.items():
            inside(staging, file_name, "bag file").write_bytes(data)
        fsync_folder(staging)
        target = inside(self.folder, name, "trial folder")
        if target.exists():  # an unindexed copy: an earlier import cut short before its index
            shutil.rmtree(target)
        staging.rename(target)
        with contextlib.suppress(OSError):  # not empty: a cut-short import's leftover stays
            staging.parent.rmdir()
        _fsync_dir(self.folder)
        self._append_index(dataclasses.replace(record, bag=name))
        return True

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
