"""The pick_demo cell end to end in a subprocess: it picks the cube and leaves a readable bag.

Checks the recording against physics, not against the demo's own report: the recorded ground
truth shows the first cube lifted with the tool, and the gripper state says it is held.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from regrasp_cell_interfaces.msg import TrialEvent

from regrasp_cell.bagio import read_campaign
from regrasp_cell.ros.conversions import points_from_cloud

pytestmark = [pytest.mark.ros, pytest.mark.campaign]

REPO = Path(__file__).resolve().parents[3]


def test_pick_demo_cell_picks_the_cube_and_records_a_readable_bag(tmp_path: Path, venv_bin):
    env = dict(os.environ, PYTHONPATH=str(REPO))  # the source tree, also before `make setup`
    done = subprocess.run(
        [str(venv_bin / "cell"), "pick_demo", "--set", f"bag_recorder.bag_root={tmp_path}"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=100,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "trial 0: grasped" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]

    read = read_campaign(tmp_path / "pick_demo")
    assert read.skipped == [] and [t.trial_id for t in read.trials] == [0]
    trial = read.trials[0]
    assert trial.outcome == "grasped"
    kinds = [m.msg.kind for m in trial.messages["/trial_events"]]
    assert kinds == [TrialEvent.TRIAL_STARTED, TrialEvent.TRIAL_ENDED]

    truth = [m.msg for m in trial.messages["/sim/ground_truth"]]
    cube_z = [t.poses[list(t.names).index("cube_0")].position.z for t in truth]
    assert cube_z[0] < 0.03  # on the table at the start
    assert cube_z[-1] > cube_z[0] + 0.13  # lifted by about 0.15 m at the end
    tool = trial.messages["/robot/tool_pose"][-1].msg.pose.position
    last = truth[-1].poses[list(truth[-1].names).index("cube_0")].position
    # the cube hangs between the fingertips (the tool frame) after the lift
    assert np.linalg.norm([tool.x - last.x, tool.y - last.y, tool.z - last.z]) < 0.01
    assert trial.messages["/gripper/state"][-1].msg.object_held

    fused = trial.messages["/cameras/fused/points"][0].msg
    points = points_from_cloud(fused)
    assert fused.header.frame_id == "world" and len(points) > 1000
    # some returns come from the lifted cube, around its recorded centre
    near = np.linalg.norm(points - [last.x, last.y, last.z], axis=1) < 0.04
    assert near.sum() > 50
    stamps = [m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec
              for m in trial.messages["/joint_states"]]
    assert stamps == sorted(stamps) and len(stamps) > 20
