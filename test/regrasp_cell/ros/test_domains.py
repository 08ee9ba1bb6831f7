"""DDS domain leases: exclusive per host, given back by a killed process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from regrasp_cell.ros.domains import (
    DOMAINS_ENV,
    LEASE_DIR_ENV,
    NoFreeDomain,
    domain_range,
    lease_domain,
)

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture
def lease_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv(LEASE_DIR_ENV, str(tmp_path))
    return tmp_path


def test_leases_are_exclusive_and_given_back(lease_folder: Path) -> None:
    ids = range(10, 13)
    first = lease_domain(11, ids)
    second = lease_domain(11, ids)  # 11 is held: the next one
    third = lease_domain(11, ids)  # wraps round to the start
    assert (first.domain_id, second.domain_id, third.domain_id) == (11, 12, 10)
    with pytest.raises(NoFreeDomain, match="10-12"):
        lease_domain(None, ids)
    second.release()
    assert not second.held
    assert lease_domain(10, ids).domain_id == 12


def test_a_killed_process_gives_its_lease_back(lease_folder: Path) -> None:
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from regrasp_cell.ros.domains import lease_domain; "
         "lease = lease_domain(20, range(20, 22)); print(lease.domain_id, flush=True); "
         "time.sleep(60)"],
        cwd=REPO, stdout=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert holder.stdout.readline().strip() == "20"
        assert lease_domain(20, range(20, 22)).domain_id == 21
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=10)
        assert lease_domain(20, range(20, 22)).domain_id == 20
    finally:
        holder.kill()
        holder.wait()


def test_the_range_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(DOMAINS_ENV, raising=False)
    assert domain_range() == range(1, 102)
    monkeypatch.setenv(DOMAINS_ENV, "90-101")
    assert domain_range() == range(90, 102)
    for bad in ("ninety", "5-2", "200-300"):
        with pytest.raises(ValueError, match=DOMAINS_ENV):
            domain_range(bad)
