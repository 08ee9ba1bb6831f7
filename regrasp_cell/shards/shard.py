"""One shard of a sharded campaign, as a Ray task runs it on some node of the cluster.

The shard leases a DDS domain on its node (`ros.domains`: no other cell of the host shares it),
starts the cell as a child process that dies with the task (a killed Ray worker takes its cell
with it; Ray then runs the task again, on this node or another), and resumes where the head's
index of the shard ends. Without a shared filesystem the cell records into a folder of this node
and every trial bag, once finished and indexed there, is sent to the head (`TrialIntake`); a
cell ended by a signal is started again, up to `max_cell_starts` times in all.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

from regrasp_cell.bagio.boundary import inside
from regrasp_cell.bagio.campaign import INDEX_FILE, TrialIndexRecord, read_index
from regrasp_cell.ros.domains import lease_domain
from regrasp_cell.shards.intake import ShardState
from regrasp_cell.shards.plan import shard_folder_name

STAGING_ENV = "REGRASP_CELL_SHARD_STAGING"
"""Environment variable naming the folder shards record into before they send (default: the
temp dir's regrasp_cell_shards)."""

FORWARD_PERIOD_S = 0.5
"""How often a running shard looks for newly finished trials to send (wall s)."""

LOG_TAIL_CHARS = 2000
PR_SET_PDEATHSIG = 1  # linux/prctl.h


class Intake(Protocol):
    """The head's intake as a shard reaches it (a Ray actor handle behind it, or the object)."""

    def indexed(self, shard: int) -> list[dict]: ...

    def put(self, shard: int, record: dict, files: dict[str, bytes]) -> bool: ...

    def started(self, shard: int, node_id: str) -> None: ...

    def ended(self, shard: int, state: ShardState, detail: str = "") -> None: ...


@dataclass(frozen=True)
class ShardJob:
    """Everything one shard needs, picklable for Ray."""

    cell_file: str
    sets: tuple[str, ...]  # the user's --set items, as typed
    runner: str  # node names in the cell
    recorder: str
    campaign: str
    shard: int
    shard_count: int
    head_folder: str  # the campaign folder on the head
    shared: bool  # the head folder is visible here: record in place
    cwd: str = ""  # the command's working folder: relative paths of the parameters mean the same
    max_cell_starts: int = 3

    @property
    def shard_name(self) -> str:
        return shard_folder_name(self.campaign, self.shard)

    def bag_root(self, node_id: str) -> Path:
        """Where this shard's cell records: the head's campaign folder itself when shared,
        else a folder of this node (one per node, so a shard moved to another node starts
        from the head's index, not from another node's files)."""
        if self.shared:
            return Path(self.head_folder)
        base = Path(os.environ.get(STAGING_ENV) or Path(tempfile.gettempdir())
                    / "regrasp_cell_shards")
        return base / node_id / self.campaign

    def cell_command(self, bag_root: Path) -> list[str]:
        command = [str(Path(sys.executable).parent / "cell"), self.cell_file]
        own = {f"{self.runner}.campaign": self.shard_name,
               f"{self.runner}.shard": str(self.shard),
               f"{self.runner}.shards": str(self.shard_count),
               f"{self.runner}.show_progress": "false",
               f"{self.recorder}.bag_root": str(bag_root)}
        for item in self.sets:
            if item.split("=", 1)[0] not in own:
                command += ["--set", item]
        for key, value in own.items():
            command += ["--set", f"{key}={value}"]
        return command


def sync_down(folder: Path, head_records: list[dict]) -> int:
    """Append to `folder`'s index the trials the head holds and this folder does not (the
    shard ran elsewhere before), so its cell resumes after them; how many were added."""
    local, _ = read_index(folder) if folder.is_dir() else ({}, [])
    missing = [r for r in head_records if r["trial_id"] not in local]
    if missing:
        folder.mkdir(parents=True, exist_ok=True)
        with (folder / INDEX_FILE).open("a") as handle:
            for record in sorted(missing, key=lambda r: r["trial_id"]):
                handle.write(json.dumps(record) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
    return len(missing)


def bag_files(folder: Path, record: TrialIndexRecord) -> dict[str, bytes] | None:
    """The files of a finished trial's bag (None when its bag is not in this folder: the
    head had it already)."""
    bag = inside(folder, record.bag, f"trial {record.trial_id}: bag")
    if not bag.is_dir():
        return None
    return {f.name: f.read_bytes() for f in sorted(bag.iterdir()) if f.is_file()}


def forward(folder: Path, shard: int, held: set[int], intake: Intake) -> int:
    """Send every trial indexed in `folder` that the head does not hold (`held`, updated);
    how many were sent."""
    if not folder.is_dir():
        return 0
    records, _ = read_index(folder)
    sent = 0
    for trial_id in sorted(set(records) - held):
        files = bag_files(folder, records[trial_id])
        if files is not None:
            intake.put(shard, asdict(records[trial_id]), files)
            sent += 1
        held.add(trial_id)
    return sent


DIE_WITH_PARENT = (
    "import ctypes, os, signal, sys\n"
    f"ctypes.CDLL(None).prctl({PR_SET_PDEATHSIG}, signal.SIGKILL)\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    sys.exit(137)\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n")
"""Started as `python -c DIE_WITH_PARENT PARENT_PID COMMAND...`: asks the kernel to SIGKILL the
process when its parent dies (kept across the exec), then becomes COMMAND; a parent gone before
that exits at once. Done in a child of its own because a preexec_fn is unsafe in Ray's threaded
worker."""


def die_with_me(command: list[str]) -> list[str]:
    """`command` made to die with this process (a killed shard leaves no cell behind)."""
    return [sys.executable, "-c", DIE_WITH_PARENT, str(os.getpid()), *command]


def _tail(path: Path) -> str:
    try:
        return path.read_text(errors="replace")[-LOG_TAIL_CHARS:]
    except OSError:
        return ""


def run_shard(job: ShardJob, intake: Intake, node_id: str) -> ShardState:
    """Run the shard's part of the campaign to its end on this node; the state it ended in."""
    root = job.bag_root(node_id)
    folder = root / job.shard_name
    head = intake.indexed(job.shard)
    held = {r["trial_id"] for r in head}
    if not job.shared:
        sync_down(folder, head)
        forward(folder, job.shard, held, intake)
    log = root / "logs" / f"{job.shard_name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    lease = lease_domain()
    try:
        for start in range(job.max_cell_starts):
            intake.started(job.shard, node_id)
            with log.open("a") as output:
                output.write(f"--- start {start + 1} on node {node_id}, shard process "
                             f"{os.getpid()}, DDS domain {lease.domain_id}, niceness "
                             f"{os.nice(0)}\n")
                output.flush()
                cell = subprocess.Popen(
                    die_with_me(job.cell_command(root)), stdout=output,
                    stderr=subprocess.STDOUT, env={**os.environ, **lease.environment()},
                    cwd=job.cwd if job.cwd and Path(job.cwd).is_dir() else root)
                try:
                    while cell.poll() is None:
                        time.sleep(FORWARD_PERIOD_S)
                        if not job.shared:
                            forward(folder, job.shard, held, intake)
                finally:
                    if cell.poll() is None:  # the task was cancelled: stop the cell cleanly
                        cell.send_signal(signal.SIGINT)
                        cell.wait()
            if not job.shared:
                forward(folder, job.shard, held, intake)
            code = cell.returncode
            if code == 0:
                intake.ended(job.shard, ShardState.DONE)
                return ShardState.DONE
            if code > 0:
                intake.ended(job.shard, ShardState.FAILED,
                             f"cell exited with code {code}: {_tail(log)}")
                return ShardState.FAILED
        intake.ended(job.shard, ShardState.FAILED,
                     f"cell killed {job.max_cell_starts} times: {_tail(log)}")
        return ShardState.FAILED
    finally:
        lease.release()
