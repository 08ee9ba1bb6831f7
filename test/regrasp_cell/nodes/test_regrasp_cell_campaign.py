"""End to end: the regrasp cell (simulated hardware, perception, recorder, runner) records a
small campaign that reads back with a RegraspTrial per trial, measured from the cameras."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from regrasp_cell.bagio import read_campaign
from regrasp_cell.regrasp.dataset import TRIALS_TOPIC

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
def test_an_ignored_close_in_the_simulator_is_a_fault_never_an_outcome(
        ros, tmp_path: Path) -> None:
    """From the first regrasp on the simulated gripper ignores every command: the regrasp's
    close leaves the fingers at 80 mm, which must end the trial as a fault (issue 18), not as
    "fingers closed on nothing" and a cube on the platform."""
    from regrasp_cell_interfaces.msg import TrialEvent
    from regrasp_cell_interfaces.srv import InjectFault

    from regrasp_cell.ros.qos import EVENT_QOS

    helper = ros.node("fault_injector")
    fault = helper.create_client(InjectFault, "/sim_world/inject_fault")
    injected: list[object] = []

    def on_event(msg: TrialEvent) -> None:
        if msg.kind == TrialEvent.STATE_ENTERED and msg.state == "REGRASP" and not injected:
            injected.append(fault.call_async(InjectFault.Request(
                kind=InjectFault.Request.GRIPPER_IGNORE, count=1000)))

    helper.create_subscription(TrialEvent, "/trial_events", on_event, EVENT_QOS)
    command = [str(Path(sys.executable).parent / "cell"), "regrasp"]
    for key, value in {
        "regrasp_runner.campaign": "ignored", "regrasp_runner.trials": 3,
        "regrasp_runner.show_progress": "false", "bag_recorder.bag_root": tmp_path,
    }.items():
        command += ["--set", f"{key}={value}"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          text=True, cwd=REPO) as cell:
        deadline = time.monotonic() + 220
        assert ros.spin_until(lambda: cell.poll() is not None, deadline - time.monotonic())
        stderr = cell.stderr.read() if cell.stderr else ""
    assert injected and injected[0].done() and injected[0].result().success
    read = read_campaign(tmp_path / "ignored", topics=[TRIALS_TOPIC])
    records = [t.first(TRIALS_TOPIC) for t in read.trials]
    assert records and all(r is not None for r in records)
    assert not [r for r in records if r.outcome in ("on_platform", "lost")], [
        (r.outcome, r.reason) for r in records]
    first = records[0]
    assert first.outcome == "fault", (first.outcome, first.reason)
    assert first.reason == ("gripper_driver: close at regrasp had no effect "
                            "(gap 80.0 mm before and after)")
    # every later trial meets the same gripper: two faults in a row end the campaign
    assert [r.outcome for r in records] == ["fault", "fault"]
    assert cell.returncode == 1 and "2 faults in a row" in stderr, stderr[-3000:]
