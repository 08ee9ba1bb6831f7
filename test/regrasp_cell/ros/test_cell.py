"""The cell command, node executables and the `ros2 run` layout, exercised as a user would."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from importlib.metadata import distribution
from pathlib import Path

import pytest
from regrasp_cell_interfaces.srv import GetCampaignIndex

from regrasp_cell.bagio import read_campaign
from regrasp_cell.bagio.campaign import read_index
from regrasp_cell.ros.registry import NODE_CLASSES

REPO = Path(__file__).resolve().parents[3]
BIN = Path(sys.executable).parent


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO)}


def demo_args(bag_root: Path, trials: int, *extra: str) -> list[str]:
    sets = {
        "bag_recorder.bag_root": bag_root,
        "demo_campaign.bag_root": bag_root,
        "demo_campaign.trials": trials,
        "demo_campaign.show_progress": "false",
    }
    args = [str(BIN / "cell"), "demo", *extra]
    for key, value in sets.items():
        args += ["--set", f"{key}={value}"]
    return args


@pytest.mark.timeout(90)
@pytest.mark.parametrize("mode", [[], ["--processes"]], ids=["embedded", "processes"])
def test_demo_cell_records_a_readable_campaign(tmp_path: Path, mode: list[str]) -> None:
    done = subprocess.run(
        demo_args(tmp_path, 8, *mode), env=env(), capture_output=True, text=True, timeout=80
    )
    assert done.returncode == 0, done.stderr[-2000:]
    read = read_campaign(tmp_path / "demo")
    assert [t.trial_id for t in read.trials] == list(range(8))
    assert all(len(t.messages["/demo/cloud"]) == 1 for t in read.trials)
    assert (tmp_path / "demo" / "report.md").read_text().count("trials read back: 8 of 8") == 1


@pytest.mark.timeout(120)
def test_sigterm_mid_campaign_then_resume_loses_and_repeats_nothing(tmp_path: Path) -> None:
    slow = ["--set", "demo_campaign.trial_period_s=0.1"]
    cell = subprocess.Popen(
        demo_args(tmp_path, 400, "--processes", *slow), env=env(),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(read_index(tmp_path / "demo")[0]) < 5:
        time.sleep(0.1)
    assert len(read_index(tmp_path / "demo")[0]) >= 5, "campaign made no progress"
    cell.send_signal(signal.SIGTERM)
    assert cell.wait(timeout=30) == 0
    stderr = cell.stderr.read()
    stopped_at = len(read_index(tmp_path / "demo")[0])
    assert stopped_at < 400
    leftovers = [p.name for p in (tmp_path / "demo").glob("trial_*")]
    assert sorted(leftovers) == [f"trial_{k:06d}" for k in range(stopped_at)], stderr

    done = subprocess.run(
        demo_args(tmp_path, stopped_at + 5), env=env(), capture_output=True, text=True, timeout=80
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"resuming demo at trial {stopped_at}" in done.stderr
    read = read_campaign(tmp_path / "demo")
    assert [t.trial_id for t in read.trials] == list(range(stopped_at + 5))
    assert read.skipped == []


def test_cell_rejects_unknown_cells_and_bad_overrides() -> None:
    bad_cell = subprocess.run(
        [str(BIN / "cell"), "no_such_cell"], env=env(), capture_output=True, text=True
    )
    assert bad_cell.returncode == 2 and "no_such_cell" in bad_cell.stderr
    bad_set = subprocess.run(
        [str(BIN / "cell"), "demo", "--set", "trials=3"], env=env(), capture_output=True, text=True
    )
    assert bad_set.returncode == 2 and "NODE.PARAM=VALUE" in bad_set.stderr


def test_ros2_run_layout_for_every_executable() -> None:
    prefix = Path(sys.prefix)
    marker = prefix / "share/ament_index/resource_index/packages/regrasp_cell"
    assert marker.is_file()
    assert (prefix / "share/regrasp_cell/package.xml").is_file()
    assert (prefix / "share/regrasp_cell/config/demo.yaml").is_file()
    scripts = {
        ep.name for ep in distribution("regrasp_cell").entry_points if ep.group == "console_scripts"
    }
    assert set(NODE_CLASSES) <= scripts
    for name in scripts:
        wrapper = prefix / "lib/regrasp_cell" / name
        assert wrapper.is_file() and os.access(wrapper, os.X_OK), name


@pytest.mark.timeout(60)
def test_lib_wrapper_starts_its_node(ros, tmp_path: Path) -> None:
    """What `ros2 run regrasp_cell bag_recorder` runs starts the recorder, and stops on SIGINT."""
    wrapper = Path(sys.prefix) / "lib/regrasp_cell/bag_recorder"
    node = subprocess.Popen(
        [str(wrapper), "--ros-args", "-p", f"bag_root:={tmp_path}"],
        env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    try:
        client = ros.node("probe").create_client(GetCampaignIndex, "/bag_recorder/get_index")
        answer = ros.call(client, GetCampaignIndex.Request(campaign="empty"), timeout_s=30)
        assert answer.success and answer.next_trial_id == 0
    finally:
        node.send_signal(signal.SIGINT)
        code = node.wait(timeout=20)
    assert code == 0, node.stderr.read()[-2000:]


def test_node_exits_with_a_message_on_a_bad_parameter() -> None:
    done = subprocess.run(
        [str(BIN / "bag_replay"), "--ros-args", "-p", "rate:=-2.0", "-p", "bag:=/x"],
        env=env(), capture_output=True, text=True, timeout=30,
    )
    assert done.returncode == 2
    assert "rate" in done.stdout


@pytest.mark.timeout(90)
def test_processes_mode_runs_a_group_of_nodes_in_one_process(tmp_path: Path) -> None:
    cell_file = tmp_path / "pair.cell.yaml"
    cell_file.write_text(
        "cell: pair\n"
        "nodes:\n"
        "  - {executable: bag_recorder, group: both}\n"
        "  - {executable: demo_campaign, group: both, required: true}\n"
        f"parameters: [{REPO / 'config' / 'demo.yaml'}]\n"
    )
    args = demo_args(tmp_path, 4, "--processes")
    args[1] = str(cell_file)
    done = subprocess.run(args, env=env(), capture_output=True, text=True, timeout=80)
    assert done.returncode == 0, done.stderr[-2000:]
    assert [t.trial_id for t in read_campaign(tmp_path / "demo").trials] == [0, 1, 2, 3]
    bad = subprocess.run(
        [str(BIN / "cell"), str(cell_file), "--group", "nope"], env=env(),
        capture_output=True, text=True, timeout=30,
    )
    assert bad.returncode == 2 and "nope" in bad.stderr


@pytest.mark.timeout(90)
def test_processes_name_the_child_that_died_and_exit_with_its_code(tmp_path: Path) -> None:
    cell_file = tmp_path / "broken.cell.yaml"
    cell_file.write_text("cell: broken\nnodes:\n  - executable: bag_recorder\n"
                         "  - executable: regrasp_runner\n    required: true\n")
    # the runner's own check refuses trials < 0 when it starts: its process exits with 2
    done = subprocess.run(
        [str(BIN / "cell"), str(cell_file), "--processes",
         "--set", f"bag_recorder.bag_root={tmp_path}", "--set", "regrasp_runner.trials=-1"],
        env=env(), capture_output=True, text=True, timeout=80)
    assert done.returncode == 2
    assert "error: regrasp_runner exited with code 2; stopping the cell" in done.stderr
