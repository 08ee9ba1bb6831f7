"""The grasp-and-drop cell through ROS: the server's demonstration-density service, and a small
campaign on the simulated hardware killed halfway and resumed without lost or repeated trials."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import GraspDensityEvaluate, GraspDensitySetParticles
from scipy.spatial.transform import Rotation

from grasp_density import grasp_drop as gd
from grasp_density.data import TRIALS_TOPIC, read_trials
from grasp_density.grasp_drop import Outcome
from grasp_density.se3_density import SE3Density
from regrasp_cell.bagio import read_campaign
from regrasp_cell.nodes.grasp_density_server import GraspDensityServer
from regrasp_cell.ros.conversions import pose_from_matrix

REPO = Path(__file__).resolve().parents[3]


def _matrix(rotvec: list[float], t_m: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t_m
    return T


@pytest.mark.ros
def test_set_particles_keeps_given_grasps_in_the_object_frame(ros, tmp_path: Path) -> None:
    node = ros.add(GraspDensityServer(context=ros.context, parameter_overrides=[
        Parameter("model_folder", value=str(tmp_path))]))
    asker = ros.node("asker")
    set_particles = asker.create_client(GraspDensitySetParticles,
                                        "/grasp_density_server/set_particles")
    evaluate = asker.create_client(GraspDensityEvaluate, "/grasp_density_server/evaluate")
    T_obj = _matrix([0.2, -0.4, 1.1], [0.5, 0.1, 0.02])
    rng = np.random.default_rng(0)
    T_world_grasps = [T_obj @ _matrix(rng.normal(0, 1, 3), rng.normal(0, 0.05, 3))
                      for _ in range(5)]
    request = GraspDensitySetParticles.Request(object="demo_knife", save=True, sigma_t_mm=8.0)
    request.grasps = PoseArray(poses=[pose_from_matrix(T) for T in T_world_grasps])
    request.object_pose = PoseStamped(pose=pose_from_matrix(T_obj))
    answer = ros.call(set_particles, request)
    assert answer.success, answer.message
    assert answer.n_particles == 5 and Path(answer.saved_path).is_file()
    density = node.densities["demo_knife"]
    assert density.sigma_t_mm == 8.0 and density.sigma_r_rad == node.config.sigma_r_rad
    # the particles are the grasps in the object frame (mm), independent of the object pose
    expected = np.array([(np.linalg.inv(T_obj) @ T)[:3, 3] * 1000 for T in T_world_grasps])
    assert np.allclose(density.positions_, expected, atol=1e-6)
    assert np.allclose(SE3Density.load(answer.saved_path).positions_, expected, atol=1e-6)
    # evaluated at the object's pose, the first grasp sits on a kernel: d = w * K(mu, mu)
    ask = GraspDensityEvaluate.Request(object="demo_knife", grasps=PoseArray(
        poses=[pose_from_matrix(T_world_grasps[0])]))
    ask.object_pose = PoseStamped(pose=pose_from_matrix(T_obj))
    d = ros.call(evaluate, ask).densities[0]
    assert d == pytest.approx(density.evaluate(expected[:1], density.quaternions_[:1])[0])
    assert d >= 0.2 * density.peak_kernel_value_
    # bad input answers success=false naming the field; the server keeps serving
    for field, bad in (("object", GraspDensitySetParticles.Request(object="a/b")),
                       ("grasps.poses", GraspDensitySetParticles.Request(object="x")),
                       ("sigma_t_mm", GraspDensitySetParticles.Request(
                           object="x", grasps=request.grasps, sigma_t_mm=float("nan")))):
        reply = ros.call(set_particles, bad)
        assert not reply.success and reply.message.startswith(field), reply.message
    zero = GraspDensitySetParticles.Request(object="x", grasps=PoseArray(poses=[
        pose_from_matrix(np.eye(4))]))
    zero.grasps.poses[0].orientation.w = 0.0
    reply = ros.call(set_particles, zero)
    assert not reply.success and "grasps.poses[0]" in reply.message


def _command(tmp_path: Path, trials_initial: int, **runner: object) -> list[str]:
    command = [str(Path(sys.executable).parent / "cell"), "grasp_drop"]
    settings = {
        "grasp_drop_runner.campaign": "e2e", "grasp_drop_runner.objects": "[knife]",
        "grasp_drop_runner.trials_initial": trials_initial,
        "grasp_drop_runner.trials_empirical": 0, "grasp_drop_runner.trials_best": 0,
        "grasp_drop_runner.show_progress": "false",
        "grasp_density_server.bag_root": tmp_path / "bags",
        "bag_recorder.bag_root": tmp_path / "bags",
        "grasp_density_server.model_folder": tmp_path / "models",
        "pose_estimator.objects": "[knife]",
    }
    settings.update({f"grasp_drop_runner.{key}": value for key, value in runner.items()})
    for key, value in settings.items():
        command += ["--set", f"{key}={value}"]
    return command


def _indexed(folder: Path) -> list[dict]:
    index = folder / "index.jsonl"
    return [json.loads(line) for line in index.read_text().splitlines()] if index.exists() else []


@pytest.mark.campaign
@pytest.mark.timeout(400)
def test_small_campaign_is_killed_and_resumed(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    folder = tmp_path / "bags" / "e2e"
    # first run: killed (SIGKILL, no clean shutdown) once a few trials are recorded
    first = subprocess.Popen(_command(tmp_path, 6), env=env, cwd=REPO, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 200
    while len(_indexed(folder)) < 3 and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    killed_after = len(_indexed(folder))
    first.send_signal(signal.SIGKILL)
    first.wait(timeout=30)
    assert killed_after >= 3, first.stderr.read()[-3000:]
    assert (tmp_path / "models" / "e2e_knife_initial.npz").is_file()
    # second run: resumes where the index ends, loads the saved initial density, finishes
    done = subprocess.run(_command(tmp_path, 6), env=env, cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "resuming e2e at trial" in done.stderr
    read = read_campaign(folder, topics=[TRIALS_TOPIC])
    assert read.skipped == []
    ids = [t.trial_id for t in read.trials]
    assert ids == list(range(len(ids))) and len(ids) >= killed_after
    records = [t.first(TRIALS_TOPIC) for t in read.trials]
    assert all(r is not None and r.trial_id == t.trial_id
               for r, t in zip(records, read.trials, strict=True))
    # the accounting: exactly the target of counted trials, classes consistent with outcomes
    outcomes = [r.outcome for r in records]
    assert gd.count(outcomes).counted == 6
    assert gd.locate(gd.protocol(["knife"], {"initial": 6}, with_demo=False,
                                 attempts_factor=20.0), outcomes).phase == 1
    assert all(r.error_class == gd.error_class(r.outcome) for r in records)
    assert all(r.object == "knife" and r.mode == "initial" for r in records)
    # grasps are recorded in the perceived object frame; the knife's estimates are accurate
    rows, _ = read_trials(folder)
    graspful = [r for r in rows if r.T_object_grasp is not None]
    assert graspful
    errors = [1000 * np.linalg.norm(r.T_world_perceived[:3, 3] - r.T_world_true[:3, 3])
              for r in rows if r.T_world_perceived is not None and r.T_world_true is not None]
    assert errors and np.median(errors) < 5.0, errors


@pytest.mark.campaign
@pytest.mark.timeout(200)
def test_best_achievable_re_drops_the_object_after_a_rejected_draw(tmp_path: Path) -> None:
    """A best-only knife campaign whose planner floor (1 m) rejects every grasp: each trial
    that step iii rejects (E_p, or no IK solution) is followed by a re-drop trial (logged, not
    counted), so no two E_p trials share an object pose (before: one pose, 14 E_p in a row)."""
    models = tmp_path / "models"
    models.mkdir()
    rng = np.random.default_rng(3)
    quaternions = Rotation.random(60, random_state=4).as_quat()  # every approach direction
    for mode in ("initial", "empirical"):
        SE3Density().fit(rng.normal(0.0, 10.0, (60, 3)), quaternions).save(
            models / f"e2e_knife_{mode}.npz")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(_command(tmp_path, 0, trials_best=3, best_n=20, planner_floor_z_m=1.0),
                          env=env, cwd=REPO, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
    read = read_campaign(tmp_path / "bags" / "e2e", topics=[TRIALS_TOPIC])
    records = [t.first(TRIALS_TOPIC) for t in read.trials]
    outcomes = [r.outcome for r in records]
    assert gd.count(outcomes).counted == 3 and outcomes.count(Outcome.PLANNER_COLLISION) == 3
    assert all(r.mode == "best" for r in records)
    rejected = [k for k, o in enumerate(outcomes)
                if o in (Outcome.PLANNER_COLLISION, Outcome.UNREACHABLE)]
    assert rejected[-1] == len(records) - 1  # the campaign ends with its third E_p
    for k in rejected[:-1]:
        assert outcomes[k + 1] == Outcome.RESPAWNED, outcomes
        assert records[k + 1].reason.startswith("re-drop"), records[k + 1].reason
    e_p = [r for r in records if r.outcome == Outcome.PLANNER_COLLISION]
    assert all(0 <= r.rejected < 20 and r.pose_valid and r.density > 0 for r in e_p)
    xy = np.array([[r.object_perceived.position.x, r.object_perceived.position.y] for r in e_p])
    gaps_mm = 1000 * np.linalg.norm(xy[:, None] - xy[None], axis=2)[np.triu_indices(3, 1)]
    assert gaps_mm.min() > 1.0, gaps_mm


def test_step_failures_are_outcomes_the_accounting_knows() -> None:
    """A timed-out or failed step ends the trial with an outcome eq. 17's accounting knows (a
    timeout once crashed a campaign in next_start)."""
    from grasp_density.grasp_drop.trials import GraspDropTrials
    from regrasp_cell.nodes.grasp_drop_runner import GraspDropRunner

    for outcome in (GraspDropRunner.timeout_outcome, GraspDropTrials.failure_outcome):
        gd.error_class(outcome)
        assert gd.next_start("best", outcome, redrop_best_rejections=True) == gd.Start.ESTIMATE
