"""demonstration_recorder through ROS: marks, tracked poses -> bags -> demonstrations file."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import ExpertDemoMark
from scipy.spatial.transform import Rotation

from box_grasping.demo_bags import demonstrations_from_campaign
from regrasp_cell.bagio import read_index
from regrasp_cell.nodes.demonstration_recorder import DemonstrationRecorder
from regrasp_cell.ros.qos import COMMAND_QOS

M = ExpertDemoMark.Request


def _pose(T: np.ndarray, frame: str = "world") -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (float(v) for v in T[:3, 3])
    o.x, o.y, o.z, o.w = (float(v) for v in Rotation.from_matrix(T[:3, :3]).as_quat())
    return msg


def _transform(xyz, rotvec) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = xyz
    return T


def test_records_demonstrations_and_converts_them(ros, tmp_path):
    ros.add(DemonstrationRecorder(context=ros.context, parameter_overrides=[
        Parameter("bag_root", value=str(tmp_path)), Parameter("campaign", value="demos")]))
    helper = ros.node("mocap")
    hand_pub = helper.create_publisher(PoseStamped, "/mocap/hand", COMMAND_QOS)
    box_pub = helper.create_publisher(PoseStamped, "/mocap/box", COMMAND_QOS)
    mark = helper.create_client(ExpertDemoMark, "/demonstration_recorder/mark")
    assert ros.spin_until(lambda: hand_pub.get_subscription_count() > 0
                          and box_pub.get_subscription_count() > 0)

    def call(**kw) -> ExpertDemoMark.Response:
        return ros.call(mark, M(**kw))

    # bad input: named fields, the node keeps serving
    bad = call(kind=M.START, box_dims_m=[0.06, -0.03, 0.03], face="+z", side="short")
    assert not bad.success and "box_dims_m" in bad.message
    assert "face" in call(kind=M.START, box_dims_m=[0.06, 0.03, 0.03], face="top",
                          side="short").message
    assert "no demonstration is open" in call(kind=M.STOP).message
    assert not call(kind=9).success

    T_box = _transform([0.5, 0.1, 0.2], [0.0, 0.0, 0.7])
    T_box_hand_true = _transform([0.01, -0.005, 0.04], [np.pi, 0.0, 0.1])
    start = call(kind=M.START, box_dims_m=[0.06, 0.045, 0.03], face="+z", side="other",
                 repetition=2)
    assert start.success and start.demo_id == 0
    assert "GRASP before any hand pose" in call(kind=M.GRASP).message
    recorder = ros.nodes[0]
    box_pub.publish(_pose(T_box))
    far = T_box @ T_box_hand_true
    far[2, 3] += 0.2  # approaching
    hand_pub.publish(_pose(far))
    assert ros.spin_until(lambda: recorder.hand_poses_n == 1 and recorder.box_poses_n == 1)
    hand_pub.publish(_pose(T_box @ T_box_hand_true))
    assert ros.spin_until(lambda: recorder.hand_poses_n == 2)
    assert call(kind=M.GRASP).success
    hand_pub.publish(_pose(far))  # lifted away after the mark: not the demonstration
    assert ros.spin_until(lambda: recorder.hand_poses_n == 3)
    assert call(kind=M.STOP, success=True).success
    # a second one aborted, a third one failed
    assert call(kind=M.START, box_dims_m=[0.03, 0.03, 0.03], face="+x", side="short").success
    assert call(kind=M.ABORT).success
    assert call(kind=M.START, box_dims_m=[0.09, 0.09, 0.09], face="+y", side="short").success
    box_pub.publish(_pose(T_box))
    hand_pub.publish(_pose(T_box))
    assert ros.spin_until(lambda: recorder.hand_poses_n == 1 and recorder.box_poses_n == 1)
    assert call(kind=M.GRASP).success and call(kind=M.STOP, success=False).success

    index, _ = read_index(tmp_path / "demos")
    assert sorted(r.outcome for r in index.values()) == ["failure", "success"]
    demos, notes = demonstrations_from_campaign(tmp_path / "demos")
    assert len(demos) == 2 and not notes
    first = demos[0]
    assert first.source == "human_mocap" and first.success and first.repetition == 2
    assert first.box_dims_m == (0.06, 0.045, 0.03) and (first.face, first.side) == ("+z", "other")
    np.testing.assert_allclose(first.T, T_box_hand_true, atol=1e-6)
    assert not demos[1].success


def test_fixed_box_pose_parameter_when_there_is_no_box_topic(ros, tmp_path):
    box_pose = [0.4, -0.1, 0.05, 0.0, 0.0, np.sin(0.3), np.cos(0.3)]
    recorder = ros.add(DemonstrationRecorder(context=ros.context, parameter_overrides=[
        Parameter("bag_root", value=str(tmp_path)), Parameter("campaign", value="fixed"),
        Parameter("box_topic", value=""), Parameter("box_pose", value=box_pose)]))
    helper = ros.node("mocap")
    hand_pub = helper.create_publisher(PoseStamped, "/mocap/hand", COMMAND_QOS)
    mark = helper.create_client(ExpertDemoMark, "/demonstration_recorder/mark")
    assert ros.spin_until(lambda: hand_pub.get_subscription_count() > 0)
    assert ros.call(mark, M(kind=M.START, box_dims_m=[0.045, 0.03, 0.015], face="-y",
                            side="other")).success
    T_box = _transform(box_pose[:3], Rotation.from_quat(box_pose[3:]).as_rotvec())
    T_box_hand = _transform([0.0, -0.02, 0.0], [np.pi / 2, 0.0, 0.0])
    hand_pub.publish(_pose(T_box @ T_box_hand))
    assert ros.spin_until(lambda: recorder.hand_poses_n == 1)
    assert ros.call(mark, M(kind=M.GRASP)).success
    assert ros.call(mark, M(kind=M.STOP, success=True)).success
    demos, notes = demonstrations_from_campaign(tmp_path / "fixed")
    assert not notes and len(demos) == 1
    np.testing.assert_allclose(demos[0].T, T_box_hand, atol=1e-6)
