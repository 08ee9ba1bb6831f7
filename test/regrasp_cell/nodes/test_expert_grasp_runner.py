"""expert_grasp_runner end to end in the simulated cell (subprocess), killed and resumed.

Two runs of `cell expert_grasping` on one object: the first stops after the expert's trial,
the second resumes at the recorder's next trial id and runs the fair baseline
(`geometric_checked`, its own planner node with `candidate_rule: box_center`) on the same
placement.
The records are checked against the bags' physics: a success is a gripper holding the object
and the object rising with the hand in the recorded ground truth.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from box_grasping.candidates import face_frame, pose_from_vector, tree_input
from box_grasping.demonstrations import Demonstration, protocol
from box_grasping.expert_tree import ExpertTree
from box_grasping.records import Outcome
from box_grasping.sim_demonstrator import DemonstratorConfig, aimed_face_pose
from regrasp_cell.bagio import read_campaign
from regrasp_cell.ros.conversions import points_from_cloud

pytestmark = [pytest.mark.ros, pytest.mark.campaign]

REPO = Path(__file__).resolve().parents[3]
OUTCOMES = {str(outcome) for outcome in Outcome}


def _policy_tree(path: Path) -> None:
    """A tree fitted on the sim demonstrator's aimed grasps (its policy without the physics run,
    which expert_demonstrate adds): fast and close to the tree the cell uses."""
    cfg, demos = DemonstratorConfig(), []
    for spec in protocol(1):
        dims = np.asarray(spec.box_dims_mm) / 1000.0
        y = aimed_face_pose(tree_input(dims, spec.face, spec.side), cfg)
        T = face_frame(dims, spec.face, spec.side) @ pose_from_vector(y)
        demos.append(Demonstration(tuple(dims), spec.face, spec.side, T, True,
                                   "synthetic_model"))
    ExpertTree().fit_demonstrations(demos).save(path)


def _cell(tmp_path: Path, venv_bin: Path, tree: Path, max_trials: int) -> str:
    env = dict(os.environ, PYTHONPATH=str(REPO), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    sets = [f"bag_recorder.bag_root={tmp_path}", f"box_grasp_planner.expert_tree_path={tree}",
            "expert_grasp_runner.objects=['cup']",
            "expert_grasp_runner.placements_per_object=1",
            "expert_grasp_runner.methods=[expert, geometric_checked]",
            f"expert_grasp_runner.max_trials={max_trials}",
            "expert_grasp_runner.show_progress=false"]
    done = subprocess.run([str(venv_bin / "cell"), "expert_grasping",
                           *[a for s in sets for a in ("--set", s)]],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=150)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    return done.stderr


def test_runner_records_both_methods_on_one_placement_and_resumes(tmp_path: Path, venv_bin):
    tree = tmp_path / "tree.npz"
    _policy_tree(tree)
    _cell(tmp_path, venv_bin, tree, 1)
    assert [t.trial_id for t in read_campaign(tmp_path / "expert_grasping").trials] == [0]
    log = _cell(tmp_path, venv_bin, tree, 2)
    assert "resuming expert_grasping at trial 1" in log

    read = read_campaign(tmp_path / "expert_grasping")
    assert read.skipped == [] and [t.trial_id for t in read.trials] == [0, 1]
    records = [t.first("/expert/trials") for t in read.trials]
    assert [r.method for r in records] == ["expert", "geometric_checked"]
    if records[1].outcome != "plan_failed":  # a chosen grasp is one of the centre grasps
        assert (records[1].face, records[1].side) == ("center", "shortest")
    assert all(r.object_name == "cup" and r.placement == 0 for r in records)
    np.testing.assert_allclose(records[0].placement_xy_yaw, records[1].placement_xy_yaw)
    for trial, r in zip(read.trials, records, strict=True):
        assert r.outcome in OUTCOMES and trial.outcome == r.outcome
        assert r.success == (r.outcome == "success")
        assert r.object_points > 200 and r.environment_points > 1000
        obj = points_from_cloud(trial.messages["/expert/object_cloud"][0].msg)
        before = r.object_pose_before.position
        # the perceived object cloud is around the true object (the audit's ground truth)
        assert np.linalg.norm(obj.mean(axis=0)[:2] - [before.x, before.y]) < 0.03
        assert "/cameras/fused/points" in trial.messages
        if r.success:
            assert trial.messages["/gripper/state"][-1].msg.object_held
            assert r.true_rise_m > 0.1
        elif r.outcome == "dropped":  # decided from the recorded gripper state, not the truth
            assert not trial.messages["/gripper/state"][-1].msg.object_held
    # the 74 mm cup (35 g) fits the 80 mm jaws: grasped in this seeded placement
    assert records[0].outcome == "success", records[0].reason
