"""pose_estimator through ROS: estimates from given and captured clouds, and its failure answers."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.msg import PoseEstimate
from regrasp_cell_interfaces.srv import CaptureClouds, EstimatePose
from scipy.spatial.transform import Rotation

from regrasp_cell.nodes.pose_estimator import PoseEstimatorNode
from regrasp_cell.perception.symmetry import SymmetryGroup, rotation_angle_rad
from regrasp_cell.perception.synthetic import (
    FINGER_EXTENT_M,
    PALM_EXTENT_M,
    cube_in_hand_scan,
    cube_on_table_scan,
)
from regrasp_cell.ros.conversions import (
    cloud_from_points,
    matrix_from_pose,
    pose_from_matrix,
    stamp_from_ns,
)
from regrasp_cell.ros.qos import EVENT_QOS


def estimator(ros, **overrides) -> PoseEstimatorNode:
    params = [Parameter("capture_service", value="/fake_camera/capture")]
    params += [Parameter(k, value=v) for k, v in overrides.items()]
    return ros.add(PoseEstimatorNode(context=ros.context, parameter_overrides=params))


def error_mm_deg(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    position = 1000 * float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    angle = np.degrees(rotation_angle_rad(T_est[:3, :3], T_true[:3, :3], SymmetryGroup.cube()))
    return position, float(angle)


def test_estimates_the_cube_on_the_table_from_a_given_cloud(ros) -> None:
    estimator(ros)
    scan = cube_on_table_scan(np.random.default_rng(5))
    client = ros.node("asker").create_client(EstimatePose, "/pose_estimator/estimate")
    seen: list[PoseEstimate] = []
    ros.node("listener").create_subscription(
        PoseEstimate, "/pose_estimator/estimates", seen.append, EVENT_QOS
    )
    request = EstimatePose.Request(
        object="cube", cloud=cloud_from_points(scan.points, "world", stamp_from_ns(1))
    )
    answer = ros.call(client, request)
    assert answer.success, answer.message
    assert answer.failure == EstimatePose.Response.NONE
    assert answer.pose.header.frame_id == "world"
    mm, deg = error_mm_deg(matrix_from_pose(answer.pose.pose), scan.T_world_object)
    assert mm < 2.0 and deg < 2.0
    assert answer.fitness > 0.6 and answer.num_points > 40
    assert ros.spin_until(lambda: len(seen) == 1)
    assert seen[0].success and seen[0].object == "cube"


def test_in_hand_estimate_removes_the_fingers_and_uses_the_hand_as_reference(ros) -> None:
    estimator(
        ros,
        finger_extent_m=list(FINGER_EXTENT_M),
        finger_center_z_m=0.0,
        palm_extent_m=list(PALM_EXTENT_M),
        palm_center_z_m=-(0.05 + PALM_EXTENT_M[2] / 2),
    )
    rng = np.random.default_rng(11)
    scan = cube_in_hand_scan(rng)
    gap = float(np.linalg.norm(scan.finger_boxes[0].center - scan.finger_boxes[1].center))
    gap -= FINGER_EXTENT_M[1]
    request = EstimatePose.Request(
        object="cube",
        cloud=cloud_from_points(scan.points, "world", stamp_from_ns(1)),
        in_hand=True,
        finger_gap_m=gap,
    )
    request.hand_pose.pose = pose_from_matrix(scan.T_world_hand)
    client = ros.node("asker").create_client(EstimatePose, "/pose_estimator/estimate")
    answer = ros.call(client, request)
    assert answer.success, answer.message
    T = matrix_from_pose(answer.pose.pose)
    mm, deg = error_mm_deg(T, scan.T_world_object)
    assert mm < 2.0 and deg < 2.0
    # the reported equivalent is the one closest to the hand's orientation
    R_hand_cube = scan.T_world_hand[:3, :3].T @ T[:3, :3]
    assert Rotation.from_matrix(R_hand_cube).magnitude() <= np.pi / 4 + 1e-6


def test_empty_cloud_is_captured_from_the_cameras(ros) -> None:
    estimator(ros)
    scan = cube_on_table_scan(np.random.default_rng(8))
    camera = ros.node("fake_camera")
    calls = []

    def capture(request: CaptureClouds.Request, response: CaptureClouds.Response):
        calls.append(request.fused_only)
        response.success = True
        response.fused = cloud_from_points(scan.points, "world", stamp_from_ns(1))
        return response

    camera.create_service(CaptureClouds, "/fake_camera/capture", capture)
    client = ros.node("asker").create_client(EstimatePose, "/pose_estimator/estimate")
    assert ros.spin_until(lambda: ros.nodes[0]._capture.service_is_ready())
    answer = ros.call(client, EstimatePose.Request(object="cube"))
    assert answer.success, answer.message
    assert calls == [True]
    mm, _ = error_mm_deg(matrix_from_pose(answer.pose.pose), scan.T_world_object)
    assert mm < 2.0


def test_no_camera_is_a_failed_answer_not_a_crash(ros) -> None:
    estimator(ros)
    client = ros.node("asker").create_client(EstimatePose, "/pose_estimator/estimate")
    answer = ros.call(client, EstimatePose.Request(object="cube"))
    assert not answer.success
    assert answer.failure == EstimatePose.Response.NO_POINTS
    assert "/fake_camera/capture" in answer.message


@pytest.mark.parametrize("case", ["unknown_object", "nan_prior", "bad_roi", "plane_only"])
def test_bad_requests_are_answered_with_the_field_or_reason(ros, case: str) -> None:
    estimator(ros)
    client = ros.node("asker").create_client(EstimatePose, "/pose_estimator/estimate")
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(-0.2, 0.2, (4000, 2)), np.zeros(4000)])
    request = EstimatePose.Request(
        object="cube", cloud=cloud_from_points(table, "world", stamp_from_ns(1))
    )
    expected_failure, text = EstimatePose.Response.NO_CLUSTER, ""
    if case == "unknown_object":
        request.object = "unicorn"
        expected_failure, text = EstimatePose.Response.BAD_INPUT, "object"
    elif case == "nan_prior":
        request.use_prior = True
        request.prior.pose.position.x = float("nan")
        expected_failure, text = EstimatePose.Response.BAD_INPUT, "finite"
    elif case == "bad_roi":
        request.roi_min.x, request.roi_max.x = 0.5, 0.1
        expected_failure, text = EstimatePose.Response.BAD_INPUT, "roi"
    answer = ros.call(client, request)
    assert not answer.success
    assert answer.failure == expected_failure
    assert text in answer.message
    # and the node still answers a good request afterwards
    scan = cube_on_table_scan(np.random.default_rng(1))
    good = EstimatePose.Request(
        object="cube", cloud=cloud_from_points(scan.points, "world", stamp_from_ns(1))
    )
    assert ros.call(client, good).success


@pytest.mark.parametrize("captured", [False, True])
def test_a_cloud_over_max_cloud_points_is_refused_naming_the_limit(ros, captured: bool) -> None:
    scan = cube_on_table_scan(np.random.default_rng(3))
    limit = len(scan.points) - 1
    estimator(ros, max_cloud_points=limit)
    cloud = cloud_from_points(scan.points, "world", stamp_from_ns(1))

    def capture(request: CaptureClouds.Request, response: CaptureClouds.Response):
        response.success = True
        response.fused = cloud
        return response

    ros.node("fake_camera").create_service(CaptureClouds, "/fake_camera/capture", capture)
    assert ros.spin_until(lambda: ros.nodes[0]._capture.service_is_ready())
    client = ros.node("asker").create_client(EstimatePose, "/pose_estimator/estimate")
    request = EstimatePose.Request(object="cube", cloud=EstimatePose.Request().cloud if captured
                                   else cloud)
    answer = ros.call(client, request)
    assert not answer.success and answer.failure == EstimatePose.Response.BAD_INPUT
    assert "max_cloud_points" in answer.message and str(limit) in answer.message
    fewer = cloud_from_points(scan.points[:limit], "world", stamp_from_ns(1))
    assert ros.call(client, EstimatePose.Request(object="cube", cloud=fewer)).success


def test_bad_parameters_stop_the_node(ros) -> None:
    with pytest.raises(ValueError, match="camera_positions_m"):
        PoseEstimatorNode(
            context=ros.context,
            parameter_overrides=[Parameter("camera_positions_m", value=[1.0, 2.0])],
        )


def test_max_cloud_points_set_at_run_time_bounds_the_next_estimate(ros) -> None:
    from rcl_interfaces.srv import SetParameters

    scan = cube_on_table_scan(np.random.default_rng(3))
    estimator(ros)
    cloud = cloud_from_points(scan.points, "world", stamp_from_ns(1))
    client = ros.node("asker").create_client(EstimatePose, "/pose_estimator/estimate")
    assert ros.call(client, EstimatePose.Request(object="cube", cloud=cloud)).success
    setter = ros.node("ros2_param").create_client(SetParameters, "/pose_estimator/set_parameters")
    limit = len(scan.points) - 1
    [done] = ros.call(setter, SetParameters.Request(parameters=[
        Parameter("max_cloud_points", value=limit).to_parameter_msg()])).results
    assert done.successful
    answer = ros.call(client, EstimatePose.Request(object="cube", cloud=cloud))
    assert not answer.success and answer.failure == EstimatePose.Response.BAD_INPUT
    assert f"max_cloud_points {limit}" in answer.message
    [bad] = ros.call(setter, SetParameters.Request(parameters=[
        Parameter("max_cloud_points", value=0).to_parameter_msg()])).results
    assert not bad.successful and "max_cloud_points" in bad.reason
