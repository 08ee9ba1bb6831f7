"""DDS domain leases: exclusive per host, given back by a killed process, distinct under
concurrent starts; a cell refuses a domain another process holds."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from regrasp_cell.ros.domains import (
    DOMAINS_ENV,
    HELD_ENV,
    LEASE_DIR_ENV,
    NoFreeDomain,
    domain_range,
    held_by_parent,
    lease_domain,
    lease_exact,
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


def test_concurrent_starts_get_distinct_domains(lease_folder: Path) -> None:
    holders = [subprocess.Popen(
        [sys.executable, "-c",
         "import sys; from regrasp_cell.ros.domains import lease_domain; "
         "lease = lease_domain(30, range(30, 36)); print(lease.domain_id, flush=True); "
         "sys.stdin.read()"],
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)}) for _ in range(6)]
    try:
        ids = [int(h.stdout.readline()) for h in holders]
        assert sorted(ids) == list(range(30, 36))
    finally:
        for holder in holders:
            holder.kill()
            holder.wait()


def test_an_exact_lease_is_refused_while_held_and_children_know_it_is_held(
        lease_folder: Path) -> None:
    lease = lease_exact(7)
    with pytest.raises(NoFreeDomain, match="DDS domain 7 is in use"):
        lease_exact(7)
    env = lease.environment()
    assert env == {"ROS_DOMAIN_ID": "7", HELD_ENV: "7"} and held_by_parent(env)
    assert not held_by_parent({"ROS_DOMAIN_ID": "8", HELD_ENV: "7"})
    assert not held_by_parent({"ROS_DOMAIN_ID": "7"})
    with pytest.raises(ValueError, match="within 0-232"):
        lease_exact(300)
    lease.release()
    lease_exact(7).release()


def test_a_cell_refuses_a_domain_another_process_holds(
        lease_folder: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from regrasp_cell.ros import cell

    monkeypatch.delenv(HELD_ENV, raising=False)
    held = lease_exact(9)
    try:
        assert cell.main(["regrasp", "--domain", "9"]) == 2
        assert "DDS domain 9 is in use" in capsys.readouterr().err
        monkeypatch.setenv("ROS_DOMAIN_ID", "9")
        assert cell.main(["regrasp"]) == 2
        assert cell.main(["regrasp", "--domain", "nine"]) == 2
        assert "--domain wants a domain id or auto" in capsys.readouterr().err
    finally:
        held.release()
