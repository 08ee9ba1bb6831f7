"""grasp_density_server through ROS: answers compared with the core grasp_density's own."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import (
    CheckReachability,
    GraspDensityBestAchievable,
    GraspDensityEvaluate,
    GraspDensityFit,
    GraspDensitySample,
    GraspDensitySet,
)
from scipy.spatial.transform import Rotation
from std_srvs.srv import Trigger

from grasp_density import quaternion as quat
from grasp_density import visual_cues as vc
from grasp_density.importance import importance_weights, paper_constant
from grasp_density.se3_density import SE3Density
from regrasp_cell.nodes.grasp_density_server import GraspDensityServer, arrays_to_poses
from regrasp_cell.ros.conversions import cloud_from_points, pose_from_matrix, stamp_from_ns
from regrasp_cell.testing.grasp_drop_bags import write_grasp_drop_campaign

REPO = Path(__file__).resolve().parents[3]
OBJECT_ROT = Rotation.from_euler("zyx", [40.0, -15.0, 25.0], degrees=True)
OBJECT_T_M = np.array([0.45, -0.12, 0.08])


def object_matrix_m() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = OBJECT_ROT.as_matrix()
    T[:3, 3] = OBJECT_T_M
    return T


def object_pose(frame: str = "world") -> PoseStamped:
    pose = PoseStamped(pose=pose_from_matrix(object_matrix_m()))
    pose.header.frame_id = frame
    return pose


def object_matrix_mm() -> np.ndarray:
    T = object_matrix_m()
    T[:3, 3] *= 1000.0
    return T


def two_cluster_density() -> SE3Density:
    """Heavy cluster at object x = +60 mm, light one at x = -60 mm (object frame)."""
    rng = np.random.default_rng(3)
    p = np.vstack([rng.normal([60.0, 0.0, 0.0], 3.0, (30, 3)),
                   rng.normal([-60.0, 0.0, 0.0], 3.0, (30, 3))])
    q = quat.canonical(Rotation.from_rotvec(rng.normal(0.0, 0.05, (60, 3))).as_quat())
    w = np.r_[np.full(30, 4.0), np.full(30, 1.0)]
    return SE3Density().fit(p, q, w)


def server(ros, folder, **overrides) -> GraspDensityServer:
    params = [Parameter("model_folder", value=str(folder))]
    params += [Parameter(k, value=v) for k, v in overrides.items()]
    return ros.add(GraspDensityServer(context=ros.context, parameter_overrides=params))


def client(ros, srv_type, name: str):
    return ros.node(f"asker_{name}").create_client(srv_type, f"/grasp_density_server/{name}")


def world_grasps_from_object(p_obj_mm, q_obj) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame grasps (mm) moved to the world with scipy (independent of the node)."""
    T = object_matrix_mm()
    p = p_obj_mm @ T[:3, :3].T + T[:3, 3]
    q = (OBJECT_ROT * Rotation.from_quat(q_obj)).as_quat()
    return p, q


def pose_array(p_mm, q, frame: str = "world") -> PoseArray:
    out = PoseArray(poses=arrays_to_poses(np.asarray(p_mm), np.asarray(q)))
    out.header.frame_id = frame
    return out


def test_evaluate_matches_the_aligned_core_density_and_rejects_bad_poses(ros, tmp_path) -> None:
    h = two_cluster_density()
    h.save(tmp_path / "pan.npz")
    server(ros, tmp_path)
    evaluate = client(ros, GraspDensityEvaluate, "evaluate")
    rng = np.random.default_rng(8)
    p_obj, q_obj = h.sample(40, rng=rng)
    p_obj = np.vstack([p_obj, [[0.0, 300.0, 0.0]]])  # far from every particle
    q_obj = np.vstack([q_obj, [[0.0, 0.0, 0.0, 1.0]]])
    p, q = world_grasps_from_object(p_obj, q_obj)
    answer = ros.call(evaluate, GraspDensityEvaluate.Request(
        object="pan", grasps=pose_array(p, q), object_pose=object_pose()))
    assert answer.success, answer.message
    got = np.array(answer.densities)
    # the object-frame density at the object-frame grasps, and the core's aligned density
    np.testing.assert_allclose(got, h.evaluate(p_obj, q_obj), rtol=1e-6, atol=1e-30)
    np.testing.assert_allclose(
        got, h.aligned(object_matrix_mm()).evaluate(p, q), rtol=1e-6, atol=1e-30)
    assert got[:-1].min() > 1e3 * got[-1] and got[:-1].min() > 0

    bad = pose_array(p[:5], q[:5])
    bad.poses[3].orientation.w = 0.0
    bad.poses[3].orientation.x = bad.poses[3].orientation.y = bad.poses[3].orientation.z = 0.0
    answer = ros.call(evaluate, GraspDensityEvaluate.Request(
        object="pan", grasps=bad, object_pose=object_pose()))
    assert not answer.success and "grasps.poses[3]" in answer.message
    nan = pose_array(p[:2], q[:2])
    nan.poses[1].position.x = float("nan")
    answer = ros.call(evaluate, GraspDensityEvaluate.Request(
        object="pan", grasps=nan, object_pose=object_pose()))
    assert not answer.success and "grasps.poses[1]" in answer.message
    zero_object = object_pose()
    zero_object.pose.orientation.w = 0.0
    zero_object.pose.orientation.x = zero_object.pose.orientation.y = 0.0
    zero_object.pose.orientation.z = 0.0
    answer = ros.call(evaluate, GraspDensityEvaluate.Request(
        object="pan", grasps=pose_array(p[:2], q[:2]), object_pose=zero_object))
    assert not answer.success and "object_pose" in answer.message
    answer = ros.call(evaluate, GraspDensityEvaluate.Request(
        object="mug", grasps=pose_array(p[:2], q[:2]), object_pose=object_pose()))
    assert not answer.success and "object" in answer.message and "mug" in answer.message
    answer = ros.call(evaluate, GraspDensityEvaluate.Request(
        object="pan", grasps=pose_array(p[:2], q[:2], "camera"), object_pose=object_pose()))
    assert not answer.success and "grasps.header.frame_id" in answer.message
    answer = ros.call(evaluate, GraspDensityEvaluate.Request(
        object="pan", grasps=PoseArray(), object_pose=object_pose()))
    assert not answer.success and "grasps.poses" in answer.message
    # still serving
    answer = ros.call(evaluate, GraspDensityEvaluate.Request(
        object="pan", grasps=pose_array(p[:3], q[:3]), object_pose=object_pose()))
    assert answer.success and np.allclose(answer.densities, got[:3], rtol=1e-6)


def test_sample_draws_sorted_grasps_near_the_aligned_particles(ros, tmp_path) -> None:
    h = two_cluster_density()
    h.save(tmp_path / "pan.npz")
    server(ros, tmp_path, max_samples=500)
    sample = client(ros, GraspDensitySample, "sample")
    answer = ros.call(sample, GraspDensitySample.Request(
        object="pan", n=400, object_pose=object_pose(), sort_by_density=True))
    assert answer.success, answer.message
    assert answer.grasps.header.frame_id == "world" and len(answer.grasps.poses) == 400
    d = np.array(answer.densities)
    assert np.all(np.diff(d) <= 0)
    raw = np.array([[g.position.x, g.position.y, g.position.z, g.orientation.x, g.orientation.y,
                     g.orientation.z, g.orientation.w] for g in answer.grasps.poses])
    p_mm, q = raw[:, :3] * 1000.0, raw[:, 3:]
    aligned = h.aligned(object_matrix_mm())
    np.testing.assert_allclose(d, aligned.evaluate(p_mm, q), rtol=1e-5)
    # back in the object frame, positions sit in the two clusters, 4:1 by weight
    p_obj = (p_mm - object_matrix_mm()[:3, 3]) @ OBJECT_ROT.as_matrix()
    assert np.all(np.abs(np.abs(p_obj[:, 0]) - 60.0) < 50.0)
    assert 0.72 < np.mean(p_obj[:, 0] > 0) < 0.88
    assert np.all(np.abs(p_obj[:, 1:]) < 50.0)

    for n in (0, 501):
        answer = ros.call(sample, GraspDensitySample.Request(
            object="pan", n=n, object_pose=object_pose()))
        assert not answer.success and answer.message.startswith("n:")
    answer = ros.call(sample, GraspDensitySample.Request(
        object="ghost", n=5, object_pose=object_pose()))
    assert not answer.success and answer.message.startswith("object:")
    answer = ros.call(sample, GraspDensitySample.Request(
        object="pan", n=5, object_pose=object_pose()))
    assert answer.success and len(answer.grasps.poses) == 5


def test_best_achievable_checks_in_density_order_with_the_reachability_service(
    ros, tmp_path
) -> None:
    h = two_cluster_density()
    h.save(tmp_path / "pan.npz")
    server(ros, tmp_path, reachability_service="/fake_arm/check_reachability",
           reachability_batch=16, reachability_timeout_s=2.0)
    seen: list[PoseArray] = []
    T = object_matrix_m()

    def reach(request, response):
        seen.append(request.poses)
        p = np.array([[g.position.x, g.position.y, g.position.z] for g in request.poses.poses])
        x_obj = ((p - T[:3, 3]) @ T[:3, :3])[:, 0]
        response.reachable = (x_obj < 0.0).tolist()  # only the light cluster is in reach
        response.position_error_m = np.where(x_obj < 0.0, 1e-4, np.inf).tolist()
        response.orientation_error_rad = np.where(x_obj < 0.0, 2e-3, np.inf).tolist()
        response.success = True
        return response

    ros.node("fake_arm").create_service(CheckReachability, "/fake_arm/check_reachability", reach)
    best = client(ros, GraspDensityBestAchievable, "best_achievable")
    answer = ros.call(best, GraspDensityBestAchievable.Request(
        object="pan", object_pose=object_pose(), n=200))
    assert answer.success, answer.message
    checked = [g for batch in seen for g in batch.poses]
    assert all(batch.header.frame_id == "world" for batch in seen)
    assert answer.checked == len(checked) and all(len(b.poses) == 16 for b in seen)
    p = np.array([[g.position.x, g.position.y, g.position.z] for g in checked])
    q = np.array([[g.orientation.x, g.orientation.y, g.orientation.z, g.orientation.w]
                  for g in checked])
    d = h.aligned(object_matrix_mm()).evaluate(p * 1000.0, q)
    assert np.all(np.diff(d) <= 1e-9 * d.max())  # sent in decreasing density
    x_obj = ((p - T[:3, 3]) @ T[:3, :3])[:, 0]
    first = int(np.flatnonzero(x_obj < 0)[0])
    # the heavy cluster's grasps come first; the hit is in the batch that was checked last
    assert answer.rejected == first and first > 16 and len(checked) == 16 * (first // 16 + 1)
    got = answer.grasp.pose
    assert np.allclose([got.position.x, got.position.y, got.position.z], p[first])
    assert np.isclose(answer.density, d[first], rtol=1e-6)
    assert answer.grasp.header.frame_id == "world"
    assert answer.position_error_m == 1e-4 and answer.orientation_error_rad == 2e-3

    far = object_pose()
    answer = ros.call(best, GraspDensityBestAchievable.Request(object="pan", object_pose=far, n=0))
    assert not answer.success and answer.message.startswith("n:")


def test_best_achievable_reports_no_reachable_grasp_and_a_missing_service(ros, tmp_path) -> None:
    two_cluster_density().save(tmp_path / "pan.npz")
    server(ros, tmp_path, reachability_service="/fake_arm/check_reachability",
           reachability_timeout_s=0.5)
    best = client(ros, GraspDensityBestAchievable, "best_achievable")
    answer = ros.call(best, GraspDensityBestAchievable.Request(
        object="pan", object_pose=object_pose(), n=20))
    assert not answer.success and "not available" in answer.message

    def none(request, response):
        response.reachable = [False] * len(request.poses.poses)
        response.success = True
        return response

    ros.node("fake_arm").create_service(CheckReachability, "/fake_arm/check_reachability", none)
    answer = ros.call(best, GraspDensityBestAchievable.Request(
        object="pan", object_pose=object_pose(), n=120))
    assert not answer.success and answer.rejected == 120 and answer.checked == 120
    assert "none of the 120" in answer.message


def test_other_services_are_answered_while_best_achievable_waits_for_reachability(
    ros, tmp_path
) -> None:
    """best_achievable, waiting for a reachability service that is not there yet, holds none
    of the node's other services; it goes on once the service appears."""
    two_cluster_density().save(tmp_path / "pan.npz")
    node = server(ros, tmp_path, reachability_service="/fake_arm/check_reachability",
                  reachability_timeout_s=60.0)
    waiting = threading.Event()
    is_ready = node._reach.service_is_ready

    def observed() -> bool:
        waiting.set()
        return is_ready()

    node._reach.service_is_ready = observed
    best_client = client(ros, GraspDensityBestAchievable, "best_achievable")
    assert ros.spin_until(best_client.service_is_ready)
    best = best_client.call_async(GraspDensityBestAchievable.Request(
        object="pan", object_pose=object_pose(), n=20))
    assert ros.spin_until(waiting.is_set)
    status = ros.call(client(ros, Trigger, "status"), Trigger.Request())
    assert status.success and "pan" in json.loads(status.message)["objects"]
    sample = ros.call(client(ros, GraspDensitySample, "sample"), GraspDensitySample.Request(
        object="pan", object_pose=object_pose(), n=5))
    assert sample.success and len(sample.grasps.poses) == 5
    assert not best.done()

    def all_reachable(request, response):
        response.reachable = [True] * len(request.poses.poses)
        response.success = True
        return response

    ros.node("fake_arm").create_service(
        CheckReachability, "/fake_arm/check_reachability", all_reachable)
    assert ros.spin_until(best.done, timeout_s=30.0)
    assert best.result().success and best.result().rejected == 0, best.result().message


def _box_cloud_m(rng) -> tuple[np.ndarray, np.ndarray]:
    """Points on the faces of a 120 x 80 x 50 mm box in its frame (mm) and in the world (m)."""
    size = np.array([120.0, 80.0, 50.0])
    pts = []
    for ax in range(3):
        o = [k for k in range(3) if k != ax]
        for sgn in (-1.0, 1.0):
            m = int(size[o[0]] * size[o[1]] / 2.5**2)
            pt = np.zeros((m, 3))
            pt[:, o] = (rng.random((m, 2)) - 0.5) * size[o]
            pt[:, ax] = sgn * size[ax] / 2
            pts.append(pt)
    p_obj = np.vstack(pts)
    T = object_matrix_mm()
    return p_obj, (p_obj @ T[:3, :3].T + T[:3, 3]) / 1000.0


def test_set_density_from_a_cloud_and_from_a_saved_file(ros, tmp_path) -> None:
    node = server(ros, tmp_path, n_particles=300)
    set_density = client(ros, GraspDensitySet, "set_density")
    _, world = _box_cloud_m(np.random.default_rng(4))
    world = np.vstack([world, [[np.nan, np.nan, np.nan]]])  # no return: dropped
    cloud = cloud_from_points(world, "world", stamp_from_ns(1))
    answer = ros.call(set_density, GraspDensitySet.Request(
        object="box", cloud=cloud, object_pose=object_pose(), save=True), timeout_s=30.0)
    assert answer.success, answer.message
    assert answer.n_particles == 300
    h = node.densities["box"]
    # particles lie on the box edges, in the object frame: two coordinates at the half sizes
    near = np.abs(np.abs(h.positions_) - np.array([60.0, 40.0, 25.0])) < 6.0
    assert np.all(near.sum(axis=1) >= 2)
    saved = SE3Density.load(answer.saved_path)
    np.testing.assert_allclose(saved.positions_, h.positions_)

    other = two_cluster_density()
    (tmp_path / "sub").mkdir()
    other.save(tmp_path / "sub" / "pan_v2.npz")
    answer = ros.call(set_density, GraspDensitySet.Request(object="pan", path="sub/pan_v2.npz"))
    assert answer.success and answer.n_particles == 60 and answer.saved_path == ""
    np.testing.assert_allclose(node.densities["pan"].weights_, other.weights_)

    np.savez(tmp_path / "empty.npz", format_version=1, positions_mm=np.zeros((0, 3)),
             quaternions_xyzw=np.zeros((0, 4)), weights=np.zeros(0), sigma_t_mm=10.0,
             sigma_r_rad=0.1, truncation_sigmas=5.0, method="auto", max_samples=10,
             max_queries=10)
    for request, field in (
        (GraspDensitySet.Request(object="pan", path="empty.npz"), "path"),
        (GraspDensitySet.Request(object="pan", path="../pan.npz"), "path"),
        (GraspDensitySet.Request(object="pan", path="missing.npz"), "path"),
        (GraspDensitySet.Request(object="pan"), "path, cloud"),
        (GraspDensitySet.Request(object="pan", path="sub/pan_v2.npz", cloud=cloud), "path, cloud"),
        (GraspDensitySet.Request(object="../x", path="sub/pan_v2.npz"), "object"),
        (GraspDensitySet.Request(object="few", cloud=cloud_from_points(
            world[:5], "world", stamp_from_ns(1))), "cloud"),
        (GraspDensitySet.Request(object="big", cloud=cloud, n_particles=10**6), "n_particles"),
    ):
        answer = ros.call(set_density, request)
        assert not answer.success and answer.message.startswith(field + ":"), answer.message
    status = ros.call(ros.node("asker_status").create_client(
        Trigger, "/grasp_density_server/status"), Trigger.Request())
    objects = json.loads(status.message)["objects"]
    assert sorted(objects) == ["box", "pan"] and objects["box"]["n_particles"] == 300


def test_fit_weights_successes_by_eq_15_and_saves_the_empirical_density(ros, tmp_path) -> None:
    h = two_cluster_density()
    h.save(tmp_path / "pan.npz")
    node = server(ros, tmp_path)
    fit = client(ros, GraspDensityFit, "fit")
    rng = np.random.default_rng(12)
    p_obj, q_obj = h.sample(30, rng=rng)
    p, q = world_grasps_from_object(p_obj, q_obj)
    request = GraspDensityFit.Request(
        object="pan", grasps=pose_array(p, q), object_poses=PoseArray(poses=[object_pose().pose]))
    answer = ros.call(fit, request)
    assert answer.success, answer.message
    raw = importance_weights(h, p_obj, q_obj, C="paper")
    np.testing.assert_allclose(answer.weights, raw / raw.sum(), rtol=1e-6)
    assert np.isclose(answer.importance_constant, paper_constant(h))
    w = raw / raw.sum()
    assert np.isclose(answer.effective_sample_size, 1.0 / np.sum(w * w))
    empirical = node.densities["pan"]
    np.testing.assert_allclose(empirical.positions_, p_obj, atol=1e-6)
    reloaded = SE3Density.load(answer.saved_path)
    np.testing.assert_allclose(reloaded.weights_, w, rtol=1e-6)

    # one object pose per grasp, eq. 14 (C = 0), from a named source density
    node.densities["pan_h"] = h
    node.sources["pan_h"] = "test"
    request.source = "pan_h"
    request.object = "pan_eq14"
    request.weighting = GraspDensityFit.Request.UNIFORM_PRIOR
    request.object_poses = PoseArray(poses=[object_pose().pose] * 30)
    answer = ros.call(fit, request)
    assert answer.success, answer.message
    raw0 = importance_weights(h, p_obj, q_obj, C=0.0)
    np.testing.assert_allclose(answer.weights, raw0 / raw0.sum(), rtol=1e-6)
    assert answer.importance_constant == 0.0
    assert (tmp_path / "pan_eq14.npz").is_file()
    # grasps given in the object frame (no object poses), with a given C
    in_object = GraspDensityFit.Request(
        object="pan_c", source="pan_h", grasps=pose_array(p_obj, q_obj, "pan"),
        weighting=GraspDensityFit.Request.GIVEN_CONSTANT, importance_constant=1e-6)
    answer = ros.call(fit, in_object)
    assert answer.success, answer.message
    raw_c = importance_weights(h, p_obj, q_obj, C=1e-6)
    np.testing.assert_allclose(answer.weights, raw_c / raw_c.sum(), rtol=1e-6)
    assert answer.importance_constant == 1e-6

    bad = GraspDensityFit.Request(object="pan", grasps=pose_array(p, q))
    bad.grasps.poses[3].orientation.w = 0.0
    bad.grasps.poses[3].orientation.x = bad.grasps.poses[3].orientation.y = 0.0
    bad.grasps.poses[3].orientation.z = 0.0
    for request, field in (
        (bad, "grasps.poses[3]"),
        (GraspDensityFit.Request(object="pan"), "grasps.poses"),
        (GraspDensityFit.Request(object="cup", grasps=pose_array(p, q)), "object"),
        (GraspDensityFit.Request(object="pan", source="cup", grasps=pose_array(p, q)), "source"),
        (GraspDensityFit.Request(object="pan", grasps=pose_array(p, q), weighting=1,
                                 importance_constant=-1.0), "importance_constant"),
        (GraspDensityFit.Request(object="pan", grasps=pose_array(p, q), weighting=7),
         "weighting"),
        (GraspDensityFit.Request(object="pan", grasps=pose_array(p, q), object_poses=PoseArray(
            poses=[object_pose().pose] * 2)), "object_poses.poses"),
    ):
        answer = ros.call(fit, request)
        assert not answer.success and answer.message.startswith(field + ":"), answer.message
    np.testing.assert_allclose(node.densities["pan"].weights_, w, rtol=1e-6)  # kept


def test_fit_reads_a_campaigns_successes_from_its_bags(ros, tmp_path) -> None:
    plan = [("pan", "initial", "success", 3), ("pan", "initial", "empty", 2),
            ("knife", "initial", "success", 1), ("pan", "best", "success", 2)]
    grasps = write_grasp_drop_campaign(tmp_path / "bags", "run", plan)
    h = two_cluster_density()
    (tmp_path / "models").mkdir()
    h.save(tmp_path / "models" / "pan_h.npz")
    node = server(ros, tmp_path / "models", bag_root=str(tmp_path / "bags"))
    fit = client(ros, GraspDensityFit, "fit")
    request = GraspDensityFit.Request(object="pan_emp", source="pan_h", campaign="run",
                                      campaign_object="pan")
    answer = ros.call(fit, request)
    assert answer.success, answer.message
    # T' = the three successful initial pan grasps (trials 0-2), in the object frame, in mm
    T = np.stack([grasps[k] for k in range(3)])
    p_obj, q_obj = T[:, :3, 3] * 1000.0, quat.from_matrix(T[:, :3, :3])
    np.testing.assert_allclose(node.densities["pan_emp"].positions_, p_obj, atol=1e-6)
    raw = importance_weights(h, p_obj, q_obj, C="paper")
    np.testing.assert_allclose(answer.weights, raw / raw.sum(), rtol=1e-6)
    best = ros.call(fit, GraspDensityFit.Request(
        object="pan_best", source="pan_h", campaign="run", campaign_object="pan",
        campaign_mode="best"))
    assert best.success and best.n_particles == 2, best.message
    assert "skipped" not in answer.message
    # a bag that cannot be read is skipped, and the answer says which and why
    index = (tmp_path / "bags" / "run" / "index.jsonl").read_text().splitlines()
    first_bag = tmp_path / "bags" / "run" / json.loads(index[0])["bag"]
    next(first_bag.rglob("*.mcap")).write_bytes(b"not an mcap file")
    fewer = ros.call(fit, request)
    assert fewer.success and fewer.n_particles == 2, fewer.message
    assert "skipped 1 bags: " in fewer.message and "trial_000000" in fewer.message, fewer.message
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "index.jsonl").write_text("")
    for request, field in (
        (GraspDensityFit.Request(object="k", source="pan_h", campaign="../outside",
                                 campaign_object="pan"), "campaign"),
        (GraspDensityFit.Request(object="k", source="pan_h", campaign="missing",
                                 campaign_object="pan"), "campaign"),
        (GraspDensityFit.Request(object="k", source="pan_h", campaign="run",
                                 campaign_object="basket"), "campaign"),
        (GraspDensityFit.Request(object="k", source="pan_h", campaign="run",
                                 campaign_object="pan", campaign_mode="later"), "campaign_mode"),
        (GraspDensityFit.Request(object="k", source="pan_h", campaign="run",
                                 campaign_object="pan", grasps=pose_array(p_obj, q_obj, "pan")),
         "grasps"),
    ):
        answer = ros.call(fit, request)
        assert not answer.success and answer.message.startswith(field + ":"), answer.message
    assert "k" not in node.densities


@pytest.mark.timeout(120)
def test_a_dense_cloud_is_reduced_to_voxels_before_its_edges_are_found(ros, tmp_path) -> None:
    """200 k points on a 120 x 80 x 50 mm box (about 1000 neighbours a point within the edge
    radius; all pairs at once failed with bad_alloc): the density is that of the cloud's
    cloud_voxel_mm centroids, found in seconds."""
    node = server(ros, tmp_path, n_particles=200)
    rng = np.random.default_rng(6)
    size = np.array([120.0, 80.0, 50.0])
    faces = []
    for ax in range(3):
        for sign in (-1.0, 1.0):
            face = (rng.random((33_334, 3)) - 0.5) * size
            face[:, ax] = sign * size[ax] / 2
            faces.append(face)
    p_obj = np.vstack(faces)
    T = object_matrix_mm()
    world_m = ((p_obj @ T[:3, :3].T + T[:3, 3]) / 1000.0).astype(np.float32)
    answer = ros.call(client(ros, GraspDensitySet, "set_density"), GraspDensitySet.Request(
        object="box", cloud=cloud_from_points(world_m, "world", stamp_from_ns(1)),
        object_pose=object_pose()), timeout_s=60.0)
    assert answer.success, answer.message
    # the same centroids and draws outside ROS: the node's float32 cloud, back in the object frame
    points = (world_m.astype(float) * 1000.0 - T[:3, 3]) @ T[:3, :3]
    want = vc.initial_density(points, n_particles=200, rng=np.random.default_rng(0),
                              voxel_mm=node.config.cloud_voxel_mm)
    np.testing.assert_allclose(node.densities["box"].positions_, want.positions_, atol=1e-9)


@pytest.mark.timeout(120)
def test_other_services_are_answered_while_an_initial_density_is_computed(
    ros, tmp_path, monkeypatch
) -> None:
    """The initial density is held inside its computation (an event) until status has been
    answered; then it ends as usual."""
    import regrasp_cell.nodes.grasp_density_server as module

    two_cluster_density().save(tmp_path / "pan.npz")
    node = server(ros, tmp_path, n_particles=100)
    started, release = threading.Event(), threading.Event()

    def held(*args, **kwargs):
        started.set()
        release.wait(timeout=30.0)  # a backstop only: the test sets it
        return vc.initial_density(*args, **kwargs)

    monkeypatch.setattr(module, "initial_density", held)
    set_client = client(ros, GraspDensitySet, "set_density")
    assert ros.spin_until(set_client.service_is_ready)
    _, world = _box_cloud_m(np.random.default_rng(4))
    future = set_client.call_async(GraspDensitySet.Request(
        object="box", cloud=cloud_from_points(world, "world", stamp_from_ns(1)),
        object_pose=object_pose()))
    assert ros.spin_until(started.is_set)
    status = ros.call(client(ros, Trigger, "status"), Trigger.Request())
    assert status.success and "pan" in json.loads(status.message)["objects"]
    assert not future.done()
    release.set()
    assert ros.spin_until(future.done, timeout_s=60.0)
    assert future.result().success and future.result().n_particles == 100
    assert "box" in node.densities


def test_parameter_file_and_bad_parameters(ros, tmp_path) -> None:
    values = yaml.safe_load((REPO / "config" / "grasp_density.yaml").read_text())
    params = dict(values["grasp_density_server"]["ros__parameters"])
    params["model_folder"] = str(tmp_path)
    node = ros.add(GraspDensityServer(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items() if k != "use_sim_time"]))
    assert node.config.max_samples == 10_000 and node.config.reachability_batch == 50
    with pytest.raises(ValueError, match="reachability_batch"):
        GraspDensityServer(context=ros.context, parameter_overrides=[
            Parameter("reachability_batch", value=0)])
    with pytest.raises(ValueError, match="sigma_t_mm"):
        GraspDensityServer(context=ros.context, parameter_overrides=[
            Parameter("sigma_t_mm", value=-1.0)])
    with pytest.raises(ValueError, match="cloud_voxel_mm"):
        GraspDensityServer(context=ros.context, parameter_overrides=[
            Parameter("cloud_voxel_mm", value=4.0)])


def test_request_limits_set_at_run_time_bound_the_next_requests(ros, tmp_path) -> None:
    from rcl_interfaces.srv import SetParameters

    two_cluster_density().save(tmp_path / "pan.npz")
    node = server(ros, tmp_path)
    sample = client(ros, GraspDensitySample, "sample")
    setter = ros.node("ros2_param").create_client(
        SetParameters, "/grasp_density_server/set_parameters")

    def set_limit(name: str, value: int) -> bool:
        [done] = ros.call(setter, SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()])).results
        return done.successful

    asked = GraspDensitySample.Request(object="pan", n=50, object_pose=object_pose())
    assert ros.call(sample, asked).success
    assert set_limit("max_samples", 49) and node.densities["pan"].max_samples == 49
    answer = ros.call(sample, asked)
    assert not answer.success and answer.message.startswith("n:") and "49" in answer.message
    assert not set_limit("max_samples", 0)
    assert node.config.max_samples == 49 and node.densities["pan"].max_samples == 49
