"""box_grasp_planner through ROS: plans match plan_grasp called directly, reachability comes
from a (fake) robot driver's CheckReachability service, and bad clouds get reasons."""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import BoxGraspPlan, CheckReachability
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from box_grasping.demonstrations import synthetic_demonstrations
from box_grasping.expert_tree import ExpertTree
from box_grasping.planner import PlannerConfig, plan_grasp, pose7_from_matrix
from box_grasping.split_t import SplitTMode
from regrasp_cell.nodes.box_grasp_planner import BoxGraspPlanner, BoxGraspPlannerConfig
from regrasp_cell.ros.conversions import (
    cloud_from_points,
    matrix_from_pose,
    points_from_cloud,
    stamp_from_ns,
)
from regrasp_cell.ros.qos import LATCHED_QOS

REACH = "/fake_robot/check_reachability"


def box_on_table(rng, ext=(0.05, 0.04, 0.12), n=3000, yaw=0.6):
    """A box standing on the table at (0.5, 0.1): its visible faces and a table grid."""
    ext = np.asarray(ext)
    areas = np.repeat([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]], 2)
    face = rng.choice(6, n, p=areas / areas.sum())
    p = rng.uniform(-0.5, 0.5, (n, 3)) * ext
    axis = face // 2
    p[np.arange(n), axis] = np.where(face % 2 == 0, -0.5, 0.5) * ext[axis]
    p = p[p[:, 2] > -ext[2] / 2 + 1e-9]
    c, s = np.cos(yaw), np.sin(yaw)
    p = p @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [0.5, 0.1, ext[2] / 2]
    g = np.linspace(-0.3, 0.3, 121)
    tx, ty = np.meshgrid(g + 0.5, g + 0.1)
    table = np.c_[tx.ravel(), ty.ravel(), np.full(tx.size, -0.001)]
    return p, table


def l_shape(rng, n=4000):
    """A standing L bracket on the table (test_split_t.py's): a 120 x 40 x 40 mm foot and a 40 x
    40 x 80 mm post, their outer faces (not the shared one, not the bottom)."""
    pts = []
    bars = (([0.44, 0.08, 0.0], [0.56, 0.12, 0.04]), ([0.44, 0.08, 0.04], [0.48, 0.12, 0.12]))
    for lo, hi in bars:
        lo, hi = np.asarray(lo), np.asarray(hi)
        ext = hi - lo
        areas = np.repeat([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]], 2)
        face = rng.choice(6, n // 2, p=areas / areas.sum())
        p = lo + rng.uniform(0, 1, (n // 2, 3)) * ext
        p[np.arange(n // 2), face // 2] = np.where(face % 2 == 0, lo[face // 2], hi[face // 2])
        pts.append(p)
    p = np.concatenate(pts)
    shared = (np.abs(p[:, 2] - 0.04) < 1e-12) & (p[:, 0] <= 0.48)
    _, table = box_on_table(rng, n=10)
    return p[~shared & (p[:, 2] > 1e-9)], table


def cloud(points, frame="world") -> PointCloud2:
    return cloud_from_points(np.asarray(points).reshape(-1, 3), frame, stamp_from_ns(1))


def as_sent(points) -> np.ndarray:
    """The points as the node receives them (float32 in the PointCloud2)."""
    return points_from_cloud(cloud(points)).astype(float)


def from_above(poses: np.ndarray) -> np.ndarray:
    return poses[:, 2, 2] < -0.99  # approach axis pointing down


class FakeReachability:
    """A robot driver's CheckReachability with a rule on the 4x4 poses; records every call."""

    def __init__(self, ros, rule, *, success: bool = True, drop_one: bool = False) -> None:
        self.rule, self.success, self.drop_one = rule, success, drop_one
        self.calls: list[tuple[str, int]] = []
        ros.node("fake_robot").create_service(CheckReachability, REACH, self.serve)

    def serve(self, request, response):
        poses = np.stack([matrix_from_pose(p) for p in request.poses.poses])
        self.calls.append((request.poses.header.frame_id, len(poses)))
        ok = np.asarray(self.rule(poses), dtype=bool)
        response.success = self.success
        response.message = "" if self.success else "IK solver crashed"
        response.reachable = [bool(v) for v in ok[: len(ok) - int(self.drop_one)]]
        response.position_error_m = [0.0] * len(response.reachable)
        response.orientation_error_rad = [0.0] * len(response.reachable)
        return response


def planner(ros, **overrides) -> BoxGraspPlanner:
    params = [Parameter("reachability_service", value=REACH)]
    params += [Parameter(k, value=v) for k, v in overrides.items()]
    return ros.add(BoxGraspPlanner(context=ros.context, parameter_overrides=params))


def client(ros):
    return ros.node("asker").create_client(BoxGraspPlan, "/box_grasp_planner/plan")


def plan(ros, asker, obj, env, **kwargs) -> BoxGraspPlan.Response:
    request = BoxGraspPlan.Request(object_cloud=cloud(obj, **kwargs), environment_cloud=cloud(env))
    # a deadline, not a sleep: planning against the simulated arm's IK can take seconds
    return ros.call(asker, request, timeout_s=60.0)


def assert_matches(answer: BoxGraspPlan.Response, direct) -> None:
    """The node's answer carries plan_grasp's result."""
    assert answer.success == direct.ok
    assert len(answer.ranked_grasps.poses) == len(direct.ranked)
    assert list(answer.grasp_face) == [g.face for g in direct.ranked]
    assert list(answer.grasp_side) == [g.side for g in direct.ranked]
    assert list(answer.grasp_box_rank) == [g.box_rank for g in direct.ranked]
    assert list(answer.grasp_object_hits) == [g.object_hits for g in direct.ranked]
    assert list(answer.grasp_environment_hits) == [g.env_hits for g in direct.ranked]
    assert list(answer.grasp_kin_feasible) == [g.kin_feasible for g in direct.ranked]
    np.testing.assert_allclose(answer.grasp_thumb_alignment,
                               [g.thumb_alignment for g in direct.ranked])
    got = np.stack([matrix_from_pose(p) for p in answer.ranked_grasps.poses])
    np.testing.assert_allclose(got, np.stack([g.T_world_hand for g in direct.ranked]), atol=1e-9)
    assert len(answer.boxes.poses) == len(direct.boxes)
    np.testing.assert_allclose(np.reshape(answer.box_extents_m, (-1, 3)),
                               [b.extent for b in direct.boxes])
    np.testing.assert_allclose(answer.box_scores, direct.box_scores)
    assert answer.split_t == direct.t_used
    assert answer.boxes_tried == len(direct.attempts)
    if direct.ok:
        np.testing.assert_allclose(matrix_from_pose(answer.grasp.pose),
                                   direct.chosen.T_world_hand, atol=1e-9)
        assert direct.ranked[answer.chosen_index] is direct.chosen
    else:
        assert answer.chosen_index == -1 and answer.message.startswith(direct.reason)


def test_box_on_table_gives_the_grasp_of_plan_grasp(ros) -> None:
    node = planner(ros)
    fake = FakeReachability(ros, from_above)
    obj, table = box_on_table(np.random.default_rng(0))
    asker = client(ros)
    assert ros.spin_until(node._reach.service_is_ready)
    answer = plan(ros, asker, obj, table)
    assert answer.success, answer.message
    direct = plan_grasp(as_sent(obj), as_sent(table), from_above)
    assert direct.ok
    assert_matches(answer, direct)
    T = matrix_from_pose(answer.grasp.pose)
    assert T[2, 2] < -0.99 and answer.grasp.header.frame_id == "world"
    # the top grasp's TCP lies on the box's axis, inside the top of the 120 mm tall box
    np.testing.assert_allclose(T[:2, 3], [0.5, 0.1], atol=2e-3)
    assert 0.08 < T[2, 3] < 0.12
    # some collision-free grasps were rejected by the driver: the check was really used
    assert 0 < sum(answer.grasp_kin_feasible) < len(answer.grasp_kin_feasible)
    assert fake.calls == [("world", len(direct.ranked))]
    assert answer.reachability_calls == 1 and answer.candidates_evaluated == 48
    assert answer.total_ms >= answer.plan_ms > 0 and answer.decompose_ms > 0


def test_boxes_are_published_as_latched_cube_markers(ros) -> None:
    node = planner(ros, check_reachability=False)
    obj, table = box_on_table(np.random.default_rng(1))
    answer = plan(ros, client(ros), obj, table)
    assert answer.success, answer.message
    seen: list[MarkerArray] = []  # a late subscriber still gets the last plan's boxes
    ros.node("viewer").create_subscription(MarkerArray, "/box_grasp_planner/boxes",
                                           seen.append, LATCHED_QOS)
    assert ros.spin_until(lambda: len(seen) == 1)
    markers = seen[0].markers
    assert markers[0].action == Marker.DELETEALL
    cubes = markers[1:]
    assert len(cubes) == len(answer.boxes.poses) >= 1
    extents = np.reshape(answer.box_extents_m, (-1, 3))
    for marker, extent, pose in zip(cubes, extents, answer.boxes.poses, strict=True):
        assert marker.type == Marker.CUBE and marker.header.frame_id == "world"
        np.testing.assert_allclose([marker.scale.x, marker.scale.y, marker.scale.z], extent)
        assert marker.pose == pose
    # the box of the 50 x 40 x 120 mm object, up to the sampling of its faces
    np.testing.assert_allclose(sorted(extents[0]), [0.04, 0.05, 0.12], atol=3e-3)
    assert node.config.check_reachability is False


def test_without_the_check_every_free_grasp_is_feasible(ros) -> None:
    planner(ros, check_reachability=False)  # no reachability service exists at all
    obj, table = box_on_table(np.random.default_rng(2))
    answer = plan(ros, client(ros), obj, table)
    direct = plan_grasp(as_sent(obj), as_sent(table))
    assert_matches(answer, direct)
    assert answer.success and all(answer.grasp_kin_feasible) and answer.reachability_calls == 0


def test_auto_t_mode_answers_the_chosen_t_and_says_how(ros) -> None:
    candidates = [2e-4, 5e-5]  # an L bracket: one box with the first, its two bars with the second
    planner(ros, check_reachability=False, split_t_mode="auto", auto_t_candidates=candidates)
    obj, table = l_shape(np.random.default_rng(5))
    answer = plan(ros, client(ros), obj, table)
    auto = PlannerConfig(t_mode=SplitTMode.AUTO, t_candidates=tuple(candidates))
    direct = plan_grasp(as_sent(obj), as_sent(table), config=auto)
    assert_matches(answer, direct)
    assert answer.success and answer.split_t == 5e-5 and len(answer.boxes.poses) == 2
    assert "t = 5e-05 chosen automatically among 0.0002, 5e-05 by description length" in (
        answer.message)


def test_expert_tree_from_npz_is_used(ros, tmp_path) -> None:
    tree = ExpertTree().fit_demonstrations(synthetic_demonstrations(np.random.default_rng(3)))
    path = tmp_path / "tree.npz"
    tree.save(path)
    planner(ros, check_reachability=False, expert_tree_path=str(path))
    obj, table = box_on_table(np.random.default_rng(4))
    answer = plan(ros, client(ros), obj, table)
    direct = plan_grasp(as_sent(obj), as_sent(table), predictor=ExpertTree.load(path))
    assert_matches(answer, direct)
    centered = plan_grasp(as_sent(obj), as_sent(table))
    # the tree's grasps differ from the geometric predictor's (tilt, depth)
    assert not np.allclose(pose7_from_matrix(direct.chosen.T_world_hand),
                           pose7_from_matrix(centered.chosen.T_world_hand), atol=1e-4)


def test_parameter_file_declares_every_parameter_with_valid_values() -> None:
    import yaml

    repo = Path(__file__).resolve().parents[3]
    values = yaml.safe_load((repo / "config/box_planner.yaml").read_text())
    values = dict(values["box_grasp_planner"]["ros__parameters"])
    assert values.pop("use_sim_time") is True
    assert set(values) == {f.name for f in fields(BoxGraspPlannerConfig)}
    config = BoxGraspPlannerConfig(**values)
    assert config.reachability_service == "/robot_driver/check_reachability"
    ours, ref = config.planner_config(), PlannerConfig()  # the file holds the paper's settings
    np.testing.assert_allclose(ours.hand.centers, ref.hand.centers)
    np.testing.assert_allclose(ours.hand.extents, ref.hand.extents)
    assert replace(ours, hand=ref.hand) == ref


def test_bad_parameters_stop_the_node_naming_them(ros, tmp_path) -> None:
    with pytest.raises(ValueError, match="expert_tree_path"):
        planner(ros, expert_tree_path=str(tmp_path / "missing.npz"))
    with pytest.raises(ValueError, match="t_recovery\\[1\\]"):
        BoxGraspPlannerConfig(t_recovery=[1e-5, float("nan")])
    with pytest.raises(ValueError, match="split_t_meaning"):
        BoxGraspPlannerConfig(split_t_meaning="volume")
    with pytest.raises(ValueError, match="palm_extent_m"):
        BoxGraspPlannerConfig(palm_extent_m=[0.1, 0.2])
    with pytest.raises(ValueError, match="split_t_mode"):
        BoxGraspPlannerConfig(split_t_mode="sometimes")
    with pytest.raises(ValueError, match="auto_t_candidates must not be empty"):
        BoxGraspPlannerConfig(split_t_mode="auto", auto_t_candidates=[])
    with pytest.raises(ValueError, match="auto_t_candidates\\[1\\]"):
        BoxGraspPlannerConfig(auto_t_candidates=[1e-5, -1.0])
    with pytest.raises(ValueError, match="auto_t_candidates must be distinct"):
        BoxGraspPlannerConfig(auto_t_candidates=[1e-5, 1e-5])
    with pytest.raises(ValueError, match="auto_t_noise_m"):
        BoxGraspPlannerConfig(auto_t_noise_m=0.0)


def test_driver_rejecting_everything_is_a_reason(ros) -> None:
    node = planner(ros)
    fake = FakeReachability(ros, lambda poses: np.zeros(len(poses), dtype=bool))
    obj, table = box_on_table(np.random.default_rng(5))
    asker = client(ros)
    assert ros.spin_until(node._reach.service_is_ready)
    answer = plan(ros, asker, obj, table)
    assert not answer.success
    assert "none kinematically feasible" in answer.message
    direct = plan_grasp(as_sent(obj), as_sent(table), lambda p: np.zeros(len(p), dtype=bool))
    assert_matches(answer, direct)
    # the paper's recovery was tried: one request per box over the three values of t
    assert len(fake.calls) == answer.reachability_calls == len(direct.attempts) == 3
    assert not any(answer.grasp_kin_feasible) and len(answer.grasp_kin_feasible) > 0


def test_failing_or_missing_driver_is_a_reason_and_the_node_keeps_serving(ros) -> None:
    node = planner(ros, reachability_timeout_s=0.3)
    obj, table = box_on_table(np.random.default_rng(6))
    asker = client(ros)
    answer = plan(ros, asker, obj, table)
    assert not answer.success and REACH in answer.message and "not available" in answer.message
    FakeReachability(ros, lambda poses: np.ones(len(poses), dtype=bool), success=False)
    assert ros.spin_until(node._reach.service_is_ready)
    answer = plan(ros, asker, obj, table)
    assert not answer.success and "IK solver crashed" in answer.message
    assert "feasibility callback failed" in answer.message


def test_short_driver_answer_is_a_reason(ros) -> None:
    node = planner(ros)
    FakeReachability(ros, lambda poses: np.ones(len(poses), dtype=bool), drop_one=True)
    obj, table = box_on_table(np.random.default_rng(7))
    asker = client(ros)
    assert ros.spin_until(node._reach.service_is_ready)
    answer = plan(ros, asker, obj, table)
    assert not answer.success and "flags for" in answer.message


def test_bad_clouds_are_answered_with_reasons_and_the_node_keeps_serving(ros) -> None:
    planner(ros, check_reachability=False)
    rng = np.random.default_rng(8)
    obj, table = box_on_table(rng)
    asker = client(ros)

    empty = plan(ros, asker, np.zeros((0, 3)), table)
    assert not empty.success and "object cloud has 0 finite points (< 20)" in empty.message
    assert empty.chosen_index == -1 and len(empty.boxes.poses) == 0

    nan = plan(ros, asker, np.full((500, 3), np.nan), table)
    assert not nan.success and "object cloud has 0 finite points" in nan.message
    assert nan.dropped_nonfinite == 500

    partly = obj.copy()
    partly[::10] = np.nan
    some_nan = plan(ros, asker, partly, table)
    assert some_nan.success and some_nan.dropped_nonfinite == len(obj[::10])
    assert f"dropped {len(obj[::10])} non-finite" in some_nan.message

    # a flat patch on the table: every grasp of its 1 mm box pushes the fingers into the table
    patch = np.c_[rng.uniform(0.0, 0.05, (500, 2)) + np.array([0.48, 0.08]), np.zeros(500)]
    planar = plan(ros, asker, patch, table)
    assert not planar.success and planar.message.startswith("no collision-free grasp")
    assert "planar" in planar.message
    # alone (no environment), the same patch is grasped from above, and said to be planar
    alone = ros.call(asker, BoxGraspPlan.Request(object_cloud=cloud(patch)))
    assert alone.success and "planar" in alone.message
    assert matrix_from_pose(alone.grasp.pose)[2, 2] < -0.99
    assert min(alone.box_extents_m) == pytest.approx(1e-3)

    wrong_frame = plan(ros, asker, obj, table, frame="camera")
    assert not wrong_frame.success
    assert "object_cloud.header.frame_id" in wrong_frame.message
    no_fields = BoxGraspPlan.Request(object_cloud=PointCloud2(width=10, height=1),
                                     environment_cloud=cloud(table))
    bad = ros.call(asker, no_fields)
    assert not bad.success and bad.message.startswith("object_cloud:")
    short = cloud(table)
    short.data = bytes(short.data)[:100]
    bad_env = ros.call(asker, BoxGraspPlan.Request(object_cloud=cloud(obj),
                                                   environment_cloud=short))
    assert not bad_env.success and bad_env.message.startswith("environment_cloud:")

    again = plan(ros, asker, obj, table)
    assert again.success and again.chosen_index == 0


@pytest.mark.ros
def test_with_the_simulated_robot_driver(ros) -> None:
    """The real reachability service of the simulated arm decides; the grasp is reachable."""
    import yaml

    from regrasp_cell.nodes.robot_driver import RobotDriver
    from regrasp_cell.nodes.sim_world import SimWorldNode

    scene = yaml.safe_dump({"cameras": [], "cubes": {"count": 1}})
    ros.add(SimWorldNode(context=ros.context, parameter_overrides=[
        Parameter("scene", value=scene), Parameter("steps_per_tick", value=24)]))
    ros.add(RobotDriver(context=ros.context))
    node = planner(ros, reachability_service="/robot_driver/check_reachability")
    # a 50 x 40 x 120 mm box well inside the arm's reach, and one beyond it (1.5 m away)
    near, table = box_on_table(np.random.default_rng(9))
    near, table = near - np.array([0.05, 0.3, 0.0]), table - np.array([0.05, 0.3, 0.0])
    away = np.array([1.0, 0.3, 0.0])
    asker = client(ros)
    assert ros.spin_until(node._reach.service_is_ready)
    answer = plan(ros, asker, near, table)
    assert answer.success, answer.message
    assert answer.reachability_calls >= 1 and answer.feasibility_ms > 0
    check = ros.node("checker").create_client(CheckReachability,
                                              "/robot_driver/check_reachability")
    request = CheckReachability.Request()
    request.poses.header.frame_id = "world"
    request.poses.poses = [answer.grasp.pose]
    assert ros.call(check, request).reachable == [True]
    answer = plan(ros, asker, near + away, table + away)
    assert not answer.success and "none kinematically feasible" in answer.message
    assert answer.reachability_calls == answer.boxes_tried == 3


def test_driver_that_never_answers_times_out_and_the_node_keeps_serving(ros) -> None:
    from rclpy.task import Future

    node = planner(ros, reachability_timeout_s=0.3)
    never = Future()

    async def hang(request, response):
        await never
        return response

    ros.node("fake_robot").create_service(CheckReachability, REACH, hang)
    obj, table = box_on_table(np.random.default_rng(10))
    asker = client(ros)
    assert ros.spin_until(node._reach.service_is_ready)
    answer = plan(ros, asker, obj, table)
    assert not answer.success and "did not answer within 0.3 s" in answer.message
    assert answer.reachability_calls == 1 and answer.total_ms > 250
    again = plan(ros, asker, obj, table)  # still serving, and the same answer
    assert not again.success and again.message == answer.message
    never.set_result(None)
