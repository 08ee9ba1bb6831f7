"""End to end: the regrasp cell (simulated hardware, perception, recorder, runner) records a
small campaign that reads back with a RegraspTrial per trial, measured from the cameras."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from regrasp_cell.bagio import read_campaign
from regrasp_cell.campaign.effects import Resend
from regrasp_cell.campaign.ports import EventKind
from regrasp_cell.regrasp.dataset import TRIALS_TOPIC
from regrasp_cell.ros.runner_node import EVENTS_TOPIC

REPO = Path(__file__).resolve().parents[3]


@pytest.mark.campaign
@pytest.mark.timeout(240)
def test_small_regrasp_campaign_end_to_end(tmp_path: Path) -> None:
    command = [str(Path(sys.executable).parent / "cell"), "regrasp"]
    for key, value in {
        "regrasp_runner.campaign": "e2e", "regrasp_runner.trials": 5,
        "regrasp_runner.show_progress": "false", "bag_recorder.bag_root": tmp_path,
    }.items():
        command += ["--set", f"{key}={value}"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=220, cwd=REPO)
    assert done.returncode == 0, done.stderr[-3000:]
    read = read_campaign(tmp_path / "e2e", topics=[TRIALS_TOPIC, "/trial_events"])
    assert read.skipped == []
    assert [t.trial_id for t in read.trials] == list(range(5))
    records = [t.first(TRIALS_TOPIC) for t in read.trials]
    assert all(r is not None for r in records)
    assert all(r.trial_id == t.trial_id for r, t in zip(records, read.trials, strict=True))
    measured = [r for r in records if r.outcome != "perception_failed"]
    assert measured, "no trial measured its state"
    # s comes from the cameras; the simulator's ground truth is recorded beside it. A campaign
    # may hold a rare misestimate, so the typical error is what is asserted.
    errors = [np.hypot(r.s[0] - r.s_true[0], r.s[1] - r.s_true[1]) for r in measured]
    assert np.median(errors) < 3.0, [(r.s, r.s_true) for r in measured]
    assert all(len(r.hidden_params_json) > 10 for r in records)
    for trial in read.trials:
        kinds = [m.msg.kind for m in trial.messages["/trial_events"]]
        assert kinds[0] == 0 and kinds[-1] == 2  # TRIAL_STARTED ... TRIAL_ENDED


@pytest.mark.campaign
@pytest.mark.timeout(240)
def test_an_ignored_close_in_the_simulator_is_a_fault_never_an_outcome(tmp_path: Path) -> None:
    """The simulated gripper dies at the first regrasp's close (its third command: the close at
    the queue pick, the open at the release, then the regrasp's close; the opens of open fingers
    are not sent): the close leaves the fingers at 80 mm, which must end the trial as a fault
    (issue 18), not as "fingers closed on nothing" and a cube on the platform, and its resend is
    in the trial's bag. The scripted fault counts commands in the simulator, so it lands on the
    same command however loaded the machine is."""
    command = [str(Path(sys.executable).parent / "cell"), "regrasp"]
    for key, value in {
        "regrasp_runner.campaign": "ignored", "regrasp_runner.trials": 3,
        "regrasp_runner.show_progress": "false", "bag_recorder.bag_root": tmp_path,
        "sim_world.fault_gripper_dead_from_command": 2,
    }.items():
        command += ["--set", f"{key}={value}"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          text=True, timeout=220, cwd=REPO)
    read = read_campaign(tmp_path / "ignored", topics=[TRIALS_TOPIC, EVENTS_TOPIC])
    records = [t.first(TRIALS_TOPIC) for t in read.trials]
    assert records and all(r is not None for r in records)
    assert not [r for r in records if r.outcome in ("on_platform", "lost")], [
        (r.outcome, r.reason) for r in records]
    first = records[0]
    assert first.outcome == "fault", (first.outcome, first.reason)
    assert first.reason == ("gripper_driver: close at regrasp had no effect "
                            "(gap 80.0 mm before and after)")
    resent = [Resend.from_detail(m.msg.reason) for m in read.trials[0].messages[EVENTS_TOPIC]
              if m.msg.kind == EventKind.COMMAND_RESENT]
    assert [(r.driver, r.command, r.attempt, r.took_effect) for r in resent] == [
        ("gripper_driver", "close at regrasp", 2, False)]
    # every later trial meets the same gripper: two faults in a row end the campaign
    assert [r.outcome for r in records] == ["fault", "fault"]
    assert done.returncode == 1 and "2 faults in a row" in done.stderr, done.stderr[-3000:]
