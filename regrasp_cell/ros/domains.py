"""DDS domain leases: no two cells, benchmarks or test harnesses on one host share a domain.

Two ROS 2 graphs on one DDS domain see each other's nodes, topics and services; two cells with
the same node names then answer each other's requests and corrupt each other's campaigns. A lease
is an exclusive `flock` on a file per domain id in a folder every process of the host shares:
the kernel gives it back when the holding file is closed or the process ends, however it ends
(SIGKILL too), so a killed process never leaves a domain taken. Python opens the lock file
close-on-exec, so child processes do not inherit the lease; the process that started them holds
it for them, and says so in their environment (`DomainLease.environment`), so that a `cell` started
by a test or a shard does not try to lease the domain its parent holds.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO

DOMAINS_ENV = "REGRASP_CELL_DOMAINS"
"""Environment variable with the domain ids to lease from, as "FIRST-LAST" (inclusive)."""

DEFAULT_DOMAINS = range(1, 102)
"""ROS 2's domain ids whose ports stay clear of Linux's ephemeral range (0 is left to hand use)."""

HELD_ENV = "REGRASP_CELL_DOMAIN_HELD"
"""Environment variable a lease holder sets for its children: the domain id it holds for them."""

DOMAIN_ENV = "ROS_DOMAIN_ID"

LEASE_DIR_ENV = "REGRASP_CELL_DOMAIN_LEASES"
"""Environment variable naming the lease folder (default: regrasp_cell_domains in the temp dir)."""


class NoFreeDomain(RuntimeError):  # noqa: N818 (the condition a caller reports)
    """Every domain id of the range is leased by another process."""


@dataclass
class DomainLease:
    """A held domain id; `release()` (or the end of the process) gives it back."""

    domain_id: int
    _file: IO[str] | None

    def release(self) -> None:
        if self._file is not None:
            self._file.close()  # closing the file drops the flock
            self._file = None

    @property
    def held(self) -> bool:
        return self._file is not None

    def environment(self) -> dict[str, str]:
        """What a child process started on this domain needs: its id, and that it is held."""
        return {DOMAIN_ENV: str(self.domain_id), HELD_ENV: str(self.domain_id)}


def held_by_parent(env: dict[str, str] | None = None) -> bool:
    """Whether the process's ROS_DOMAIN_ID is one a parent process leased for it."""
    env = dict(os.environ) if env is None else env
    return bool(env.get(HELD_ENV)) and env.get(HELD_ENV) == env.get(DOMAIN_ENV, "0")


def domain_range(text: str | None = None) -> range:
    """The ids to lease from: `text` (or $REGRASP_CELL_DOMAINS) as "FIRST-LAST", else 1-101."""
    text = os.environ.get(DOMAINS_ENV) if text is None else text
    if not text:
        return DEFAULT_DOMAINS
    first, sep, last = text.partition("-")
    try:
        ids = range(int(first), int(last if sep else first) + 1)
    except ValueError as error:
        raise ValueError(f"{DOMAINS_ENV}: expected FIRST-LAST, got {text!r}") from error
    if not ids or ids.start < 0 or ids.stop > 233:
        raise ValueError(f"{DOMAINS_ENV}: expected ids within 0-232, got {text!r}")
    return ids


def lease_dir() -> Path:
    default = Path(tempfile.gettempdir()) / "regrasp_cell_domains"
    return Path(os.environ.get(LEASE_DIR_ENV) or default)


def _try_lease(folder: Path, domain_id: int) -> DomainLease | None:
    file = open(folder / f"{domain_id}.lock", "a")  # noqa: SIM115 (held while leased)
    try:
        fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        file.close()
        return None
    return DomainLease(domain_id, file)


def lease_exact(domain_id: int) -> DomainLease:
    """Lease `domain_id` itself; NoFreeDomain when another process on this host holds it."""
    if not 0 <= domain_id <= 232:
        raise ValueError(f"{DOMAIN_ENV} must be within 0-232, got {domain_id}")
    folder = lease_dir()
    folder.mkdir(parents=True, exist_ok=True)
    lease = _try_lease(folder, domain_id)
    if lease is None:
        raise NoFreeDomain(f"DDS domain {domain_id} is in use by another cell, benchmark or test "
                           f"on this host (lease file {folder / f'{domain_id}.lock'})")
    return lease


def lease_domain(preferred: int | None = None, domains: range | None = None) -> DomainLease:
    """Lease the first free domain id of `domains` (default `domain_range()`), trying
    `preferred` first and the ids after it in turn; NoFreeDomain when all are held."""
    ids = domain_range() if domains is None else domains
    folder = lease_dir()
    folder.mkdir(parents=True, exist_ok=True)
    start = 0 if preferred is None else (preferred - ids.start) % len(ids)
    for k in range(len(ids)):
        lease = _try_lease(folder, ids[(start + k) % len(ids)])
        if lease is not None:
            return lease
    raise NoFreeDomain(f"all DDS domains {ids.start}-{ids.stop - 1} are leased by other "
                       f"processes on this host (lease files in {folder})")
