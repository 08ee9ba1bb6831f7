"""tactile_hand_driver through ROS: close on a bottle, read fingertip forces, lift it.

The independent reference is the bottle's weight: held still in the air, the fingertips'
vertical contact forces carry it (Newton's third law on the object).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import Pose
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.action import TactileHandCommand
from regrasp_cell_interfaces.msg import TactileState
from regrasp_cell_interfaces.srv import GetObjectPoses, ResetWorld, SpawnObject
from scipy.spatial.transform import Rotation

from regrasp_cell.nodes.sim_world import SimWorldNode
from regrasp_cell.nodes.tactile_hand_driver import TactileHandDriver
from regrasp_cell.ros.qos import SENSOR_QOS
from regrasp_cell.sim import objects as catalog

pytestmark = pytest.mark.ros

HAND_XY = (0.30, 0.45)
G = 9.81
Goal, Result = TactileHandCommand.Goal, TactileHandCommand.Result


def run_goal(ros, client, goal, timeout_s: float = 20.0):
    assert ros.spin_until(client.server_is_ready, 10)
    sent = client.send_goal_async(goal)
    assert ros.spin_until(sent.done, 10) and sent.result().accepted
    result = sent.result().get_result_async()
    assert ros.spin_until(result.done, timeout_s)
    return result.result().result


def bottle_z(ros, helper) -> float:
    client = helper.create_client(GetObjectPoses, "/sim_world/get_object_poses")
    answer = ros.call(client, GetObjectPoses.Request(names=["bottle"]))
    assert answer.success, answer.message
    return answer.poses[0].position.z


def test_tactile_hand_closes_on_a_bottle_reports_forces_and_lifts_it(ros):
    spec = catalog.object_spec("bottle")
    hand_z = spec.dimensions_m[2] + 0.03
    params = [
        Parameter("use_sim_time", value=True),
        Parameter("scene", value=yaml.safe_dump({"cameras": [], "cubes": {"count": 0}})),
        Parameter("randomize", value=False),  # nominal world: the bottle has its catalog mass
        Parameter("steps_per_tick", value=24),
        Parameter("tick_on_demand", value=False),  # watched from a wall-clock loop
        Parameter("tactile_hand_pose", value=[*HAND_XY, hand_z + 0.05, 1.0, 0.0, 0.0, 0.0]),
    ]
    ros.add(SimWorldNode(context=ros.context, parameter_overrides=params))
    ros.add(TactileHandDriver(context=ros.context,
                              parameter_overrides=[Parameter("use_sim_time", value=True)]))
    helper = ros.node("helper")
    states: list[TactileState] = []
    helper.create_subscription(TactileState, "/tactile/state", states.append, SENSOR_QOS)
    spawn = helper.create_client(SpawnObject, "/sim_world/spawn")
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = *HAND_XY, spec.rest_height_m
    (pose.orientation.x, pose.orientation.y, pose.orientation.z,
     pose.orientation.w) = Rotation.from_euler("z", math.pi / 2).as_quat()
    assert ros.call(spawn, SpawnObject.Request(kind="bottle", name="bottle", pose=pose)).success
    hand = ActionClient(helper, TactileHandCommand, "/tactile_hand_driver/command")

    bad = Goal(command=Goal.MOVE)
    bad.target_pose.header.frame_id = "world"
    bad.target_pose.pose.position.x = math.nan
    r = run_goal(ros, hand, bad)
    assert r.code == Result.INVALID and "position" in r.message

    move = Goal(command=Goal.MOVE)
    move.target_pose.header.frame_id = "world"
    p = move.target_pose.pose
    p.position.x, p.position.y, p.position.z = *HAND_XY, hand_z
    p.orientation.x = 1.0
    p.orientation.w = 0.0
    r = run_goal(ros, hand, move)
    assert r.code == Result.SUCCEEDED, r.message
    assert r.tactile.hand_pose.position.z == pytest.approx(hand_z, abs=5e-3)
    assert not any(r.tactile.in_contact)

    # a second command while CLOSE runs is BUSY
    assert ros.spin_until(hand.server_is_ready, 5)
    sent = hand.send_goal_async(Goal(command=Goal.CLOSE, contact_threshold=0.3, grasp_force=5.0))
    assert ros.spin_until(sent.done, 5)
    close_result = sent.result().get_result_async()
    busy = run_goal(ros, hand, Goal(command=Goal.OPEN))
    assert busy.code == Result.BUSY
    assert ros.spin_until(close_result.done, 20)
    r = close_result.result().result
    assert r.code == Result.SUCCEEDED, r.message
    assert r.tactile.state == "grasping"
    assert list(r.tactile.fingers) == ["thumb", "index", "middle", "ring"]
    assert sum(r.tactile.in_contact) >= 3
    forces = np.array([[f.x, f.y, f.z] for f in r.tactile.forces])
    assert np.linalg.norm(forces, axis=1).max() > 1.0
    assert len(r.tactile.contact_points) == len(r.tactile.contact_finger) >= 3

    z0 = bottle_z(ros, helper)
    r = run_goal(ros, hand, Goal(command=Goal.LIFT, lift_height_m=0.10))
    assert r.code == Result.SUCCEEDED, r.message
    assert bottle_z(ros, helper) - z0 > 0.08
    n = len(states)
    assert ros.spin_until(lambda: len(states) >= n + 20, 10)
    fz = np.mean([sum(f.z for f in s.forces) for s in states[-15:]])
    assert fz == pytest.approx(-spec.nominal_mass_kg * G, rel=0.12)

    # a world reset rebuilds the hand at its configured pose; the driver follows it
    reset = helper.create_client(ResetWorld, "/sim_world/reset")
    assert ros.call(reset, ResetWorld.Request(seed=3, randomize=True)).success
    n = len(states)
    assert ros.spin_until(lambda: len(states) >= n + 3, 5)
    assert states[-1].state == "open" and not any(states[-1].in_contact)
    assert states[-1].hand_pose.position.z == pytest.approx(hand_z + 0.05, abs=5e-3)
    r = run_goal(ros, hand, move)
    assert r.code == Result.SUCCEEDED and r.tactile.hand_pose.position.z == pytest.approx(
        hand_z, abs=5e-3)


def test_a_canceled_command_ends_canceled_with_the_hand_where_it_was(ros):
    params = [
        Parameter("use_sim_time", value=True),
        Parameter("scene", value=yaml.safe_dump({"cameras": [], "cubes": {"count": 0}})),
        Parameter("randomize", value=False), Parameter("steps_per_tick", value=24),
        Parameter("tactile_hand_pose", value=[*HAND_XY, 0.35, 1.0, 0.0, 0.0, 0.0]),
    ]
    ros.add(SimWorldNode(context=ros.context, parameter_overrides=params))
    driver = ros.add(TactileHandDriver(context=ros.context,
                                       parameter_overrides=[Parameter("use_sim_time", value=True)]))
    hand = ActionClient(ros.node("helper"), TactileHandCommand, "/tactile_hand_driver/command")
    move = Goal(command=Goal.MOVE, speed_m_s=0.02)  # 0.3 m at 2 cm/s: 15 sim s
    move.target_pose.header.frame_id = "world"
    target = move.target_pose.pose.position
    target.x, target.y, target.z = HAND_XY[0] + 0.3, HAND_XY[1], 0.35
    move.target_pose.pose.orientation.x, move.target_pose.pose.orientation.w = 1.0, 0.0
    assert ros.spin_until(hand.server_is_ready, 10)
    sent = hand.send_goal_async(move)
    assert ros.spin_until(sent.done, 10) and sent.result().accepted
    assert ros.spin_until(lambda: driver.hand.pose()[0][0] > HAND_XY[0] + 0.01, 20)
    canceling = sent.result().cancel_goal_async()
    assert ros.spin_until(canceling.done, 10)
    result = sent.result().get_result_async()
    assert ros.spin_until(result.done, 10)
    r = result.result().result
    assert r.code == Result.CANCELED, (r.code, r.message)
    assert not driver.hand.is_moving
    stopped_x = driver.hand.pose()[0][0]
    assert stopped_x < HAND_XY[0] + 0.2  # short of the target
    assert run_goal(ros, hand, Goal(command=Goal.OPEN)).code == Result.SUCCEEDED
    assert abs(driver.hand.pose()[0][0] - stopped_x) < 1e-3  # and stays there
