"""The project's own service and action types work between two nodes on one executor."""

from __future__ import annotations

import math

import pytest
from geometry_msgs.msg import Pose, PoseArray
from rclpy.action import ActionClient, ActionServer
from regrasp_cell_interfaces.action import MoveArm
from regrasp_cell_interfaces.srv import CheckReachability

from regrasp_cell.ros.services import guarded


def test_custom_service_round_trip_and_bad_input_answer(ros) -> None:
    server = ros.node("reach_server")

    def reach(request: CheckReachability.Request, response: CheckReachability.Response):
        radii = []
        for k, pose in enumerate(request.poses.poses):
            p = pose.position
            if not all(math.isfinite(v) for v in (p.x, p.y, p.z)):
                raise ValueError(f"poses[{k}].position must be finite")
            radii.append(math.sqrt(p.x**2 + p.y**2 + p.z**2))
        response.reachable = [r <= 0.85 for r in radii]
        response.position_error_m = [max(0.0, r - 0.85) for r in radii]
        response.success = True
        return response

    server.create_service(CheckReachability, "check_reachability", guarded(server, reach))
    client = ros.node("reach_client").create_client(CheckReachability, "check_reachability")

    request = CheckReachability.Request(poses=PoseArray())
    for x in (0.3, 0.9, 0.5):
        pose = Pose()
        pose.position.x = x
        request.poses.poses.append(pose)
    answer = ros.call(client, request)
    assert answer.success
    assert list(answer.reachable) == [True, False, True]
    assert answer.position_error_m[1] == pytest.approx(0.05, abs=1e-12)

    bad = CheckReachability.Request(poses=PoseArray())
    pose = Pose()
    pose.position.y = float("nan")
    bad.poses.poses.append(pose)
    answer = ros.call(client, bad)
    assert not answer.success
    assert "poses[0].position" in answer.message
    # the server is still serving after the bad request
    assert ros.call(client, request).success


def test_custom_action_round_trip_with_feedback(ros) -> None:
    server_node = ros.node("arm_server")

    def execute(goal_handle):
        for step in range(1, 4):
            feedback = MoveArm.Feedback(progress=step / 3)
            feedback.current_pose.pose.position.x = goal_handle.request.target_pose.pose.position.x
            goal_handle.publish_feedback(feedback)
        goal_handle.succeed()
        result = MoveArm.Result(code=MoveArm.Result.SUCCEEDED, message="reached")
        result.final_pose = goal_handle.request.target_pose
        return result

    ActionServer(server_node, MoveArm, "move_arm", execute)
    client = ActionClient(ros.node("arm_client"), MoveArm, "move_arm")
    assert ros.spin_until(client.server_is_ready)

    goal = MoveArm.Goal(mode=MoveArm.Goal.CARTESIAN, speed=0.2)
    goal.target_pose.header.frame_id = "world"
    goal.target_pose.pose.position.x = 0.42
    feedback: list[float] = []
    sent = client.send_goal_async(
        goal, feedback_callback=lambda f: feedback.append(f.feedback.progress)
    )
    assert ros.spin_until(sent.done)
    handle = sent.result()
    assert handle.accepted
    result_future = handle.get_result_async()
    assert ros.spin_until(result_future.done)
    result = result_future.result().result
    assert result.code == MoveArm.Result.SUCCEEDED
    assert result.final_pose.pose.position.x == 0.42
    assert result.final_pose.header.frame_id == "world"
    assert ros.spin_until(lambda: len(feedback) == 3, timeout_s=5)
    assert feedback == [1 / 3, 2 / 3, 1.0]


def test_an_unexpected_exception_is_an_internal_error_answer(ros) -> None:
    server = ros.node("broken_server")

    def broken(request, response):
        raise RuntimeError("disk on fire")

    server.create_service(CheckReachability, "broken", guarded(server, broken))
    client = ros.node("asker").create_client(CheckReachability, "broken")
    answer = ros.call(client, CheckReachability.Request())
    assert not answer.success
    assert answer.message == "internal error: RuntimeError: disk on fire"
    assert not ros.call(client, CheckReachability.Request()).success  # still serving
