"""Simulated cell drivers through ROS only: sim_world, robot_driver, gripper_driver, depth_camera.

Every test builds sim_world and the drivers in one process (the plugin model) on the test's
executor and talks to them only through topics, services and actions. Checks compare with
independent references: the commanded target, the ground-truth service, the cube's geometry.
"""

from __future__ import annotations

import itertools
import json
import math
import time

import numpy as np
import pybullet
import pytest
import yaml
from geometry_msgs.msg import Pose, PoseStamped
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.action import GripperCommand, MoveArm
from regrasp_cell_interfaces.msg import GripperState, ObjectPoses, WorldInfo
from regrasp_cell_interfaces.srv import (
    CaptureClouds,
    CheckReachability,
    GetObjectPoses,
    InjectFault,
    RandomizeWorld,
    RemoveObject,
    ResetWorld,
    SpawnObject,
)
from rosgraph_msgs.msg import Clock
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState, PointCloud2

from regrasp_cell.nodes.depth_camera import DepthCamera
from regrasp_cell.nodes.gripper_driver import GripperDriver
from regrasp_cell.nodes.robot_driver import RobotDriver
from regrasp_cell.nodes.sim_world import SimWorldNode
from regrasp_cell.ros.conversions import ns_from_stamp, point_from_vector, points_from_cloud
from regrasp_cell.ros.qos import LATCHED_QOS, SENSOR_QOS, SNAPSHOT_QOS

pytestmark = pytest.mark.ros

DOWN = (1.0, 0.0, 0.0, 0.0)  # tool z along world -z
CUBE_XY = (0.45, -0.20)
SMALL_CAMERAS = [
    {"name": "cam_a", "eye": [0.95, -0.20, 0.55], "target": [0.45, -0.20, 0.02],
     "width": 96, "height": 72, "fx": 100.0, "fy": 100.0},
    {"name": "cam_b", "eye": [0.45, -0.70, 0.55], "target": [0.45, -0.20, 0.02],
     "width": 96, "height": 72, "fx": 100.0, "fy": 100.0},
]


def scene_yaml(cameras: list | None = None, cubes: int = 1) -> str:
    return yaml.safe_dump({"cameras": cameras or [], "cubes": {"count": cubes}})


def sim_params(**values) -> list[Parameter]:
    return [Parameter("use_sim_time", value=True)] + [
        Parameter(k, value=v) for k, v in values.items()
    ]


def make_world(ros, cameras: list | None = None, **values) -> SimWorldNode:
    values.setdefault("scene", scene_yaml(cameras))
    values.setdefault("steps_per_tick", 24)
    # these tests watch the world from a wall-clock loop (spin_until), not from a sim-clock
    # wait, so the world ticks whenever idle (tick_on_demand: test/regrasp_cell/ros/)
    values.setdefault("tick_on_demand", False)
    return ros.add(SimWorldNode(context=ros.context, parameter_overrides=sim_params(**values)))


def make_driver(ros, cls, **values):
    return ros.add(cls(context=ros.context, parameter_overrides=sim_params(**values)))


def pose_goal(position, orientation=DOWN, frame="world", speed=0.0, linear=True,
              timeout_s=0.0, angular_speed=0.0) -> MoveArm.Goal:
    goal = MoveArm.Goal(mode=MoveArm.Goal.CARTESIAN, speed=speed, linear=linear,
                        timeout_s=timeout_s, angular_speed=angular_speed)
    goal.target_pose.header.frame_id = frame
    p, q = goal.target_pose.pose.position, goal.target_pose.pose.orientation
    p.x, p.y, p.z = (float(v) for v in position)
    q.x, q.y, q.z, q.w = (float(v) for v in orientation)
    return goal


def send(ros, client, goal, feedback=None):
    """Send a goal; returns (goal handle, result future)."""
    assert ros.spin_until(client.server_is_ready, 10), "action server not ready"
    future = client.send_goal_async(goal, feedback_callback=feedback)
    assert ros.spin_until(future.done, 10)
    handle = future.result()
    assert handle.accepted
    return handle, handle.get_result_async()


def run_goal(ros, client, goal, timeout_s: float = 20.0, feedback=None):
    _, result = send(ros, client, goal, feedback)
    assert ros.spin_until(result.done, timeout_s), "goal did not finish"
    return result.result().result


def ground_truth(ros, helper, name: str) -> tuple[np.ndarray, np.ndarray]:
    client = helper.create_client(GetObjectPoses, "/sim_world/get_object_poses")
    answer = ros.call(client, GetObjectPoses.Request(names=[name]))
    assert answer.success, answer.message
    p, q = answer.poses[0].position, answer.poses[0].orientation
    return np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])


def hidden_params(ros, helper) -> dict:
    infos: list[WorldInfo] = []
    helper.create_subscription(WorldInfo, "/sim/world_info", infos.append, LATCHED_QOS)
    assert ros.spin_until(lambda: bool(infos), 5)
    return json.loads(infos[-1].hidden_params_json)


def quat_angle_deg(a, b) -> float:
    return float(np.degrees((Rotation.from_quat(a).inv() * Rotation.from_quat(b)).magnitude()))


# --------------------------------------------------------------------------------- sim_world
def test_clock_advances_world_info_latched_and_reset_reproduces_hidden_params(ros):
    make_world(ros)
    helper = ros.node("helper")
    clocks: list[int] = []
    infos: list[WorldInfo] = []
    truths: list[ObjectPoses] = []
    helper.create_subscription(Clock, "/clock", lambda m: clocks.append(ns_from_stamp(m.clock)),
                               10)
    helper.create_subscription(WorldInfo, "/sim/world_info", infos.append, LATCHED_QOS)
    helper.create_subscription(ObjectPoses, "/sim/ground_truth", truths.append, 10)
    assert ros.spin_until(lambda: len(clocks) >= 5 and infos and truths, 10)
    assert all(b > a for a, b in itertools.pairwise(clocks))
    # 24 steps of 1/240 s per tick: consecutive clock messages are 0.1 sim s apart
    gaps = np.diff(clocks)
    assert np.all(gaps % 100_000_000 == 0) and gaps.min() == 100_000_000
    first = json.loads(infos[0].hidden_params_json)
    assert infos[0].seed == 0 and first["seed"] == 0 and infos[0].randomized
    assert "cube_0" in truths[-1].names and truths[-1].header.frame_id == "world"

    reset = helper.create_client(ResetWorld, "/sim_world/reset")
    a = ros.call(reset, ResetWorld.Request(seed=7, randomize=True))
    t_before = clocks[-1]
    b = ros.call(reset, ResetWorld.Request(seed=8, randomize=True))
    c = ros.call(reset, ResetWorld.Request(seed=7, randomize=True))
    nominal = ros.call(reset, ResetWorld.Request(seed=7, randomize=False))
    assert a.success and b.success and c.success and nominal.success
    assert a.hidden_params_json == c.hidden_params_json
    assert a.hidden_params_json != b.hidden_params_json
    assert json.loads(a.hidden_params_json)["seed"] == 7
    assert json.loads(nominal.hidden_params_json)["nominal"] is True
    assert ros.spin_until(lambda: infos[-1].seed == 7 and not infos[-1].randomized, 5)
    # the clock keeps running forward across resets
    n = len(clocks)
    assert ros.spin_until(lambda: len(clocks) > n + 2, 5)
    assert clocks[-1] > t_before


def test_spawn_remove_faults_and_bad_requests_never_kill_the_node(ros):
    make_world(ros)
    helper = ros.node("helper")
    spawn = helper.create_client(SpawnObject, "/sim_world/spawn")
    remove = helper.create_client(RemoveObject, "/sim_world/remove")
    fault = helper.create_client(InjectFault, "/sim_world/inject_fault")

    unknown = ros.call(spawn, SpawnObject.Request(kind="flying_saucer", pose=Pose()))
    assert not unknown.success and "flying_saucer" in unknown.message
    bad_pose = Pose()
    bad_pose.position.x = math.nan
    bad = ros.call(spawn, SpawnObject.Request(kind="cube", pose=bad_pose))
    assert not bad.success and "pose.position" in bad.message
    zero_q = Pose()
    zero_q.orientation.w = 0.0
    bad = ros.call(spawn, SpawnObject.Request(kind="cube", pose=zero_q))
    assert not bad.success and "orientation" in bad.message

    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = 0.30, 0.35, 0.10
    pose.orientation.w = 1.0
    ok = ros.call(spawn, SpawnObject.Request(kind="cube", name="dropped", pose=pose, scale=0.8))
    assert ok.success and ok.name == "dropped"
    dup = ros.call(spawn, SpawnObject.Request(kind="cube", name="dropped", pose=pose))
    assert not dup.success and "dropped" in dup.message
    # it falls onto the table and rests with its centre at half its (scaled) size
    size = 0.8 * hidden_params(ros, helper)["object_size_m"]
    clocks: list = []
    helper.create_subscription(Clock, "/clock", clocks.append, 10)
    assert ros.spin_until(lambda: len(clocks) >= 12, 10)  # > 1 sim s
    pos, _ = ground_truth(ros, helper, "dropped")
    assert pos[2] == pytest.approx(size / 2, abs=1.5e-3)
    assert pos[:2] == pytest.approx([0.30, 0.35], abs=5e-3)

    nudge = InjectFault.Request(kind=InjectFault.Request.NUDGE, target="dropped")
    nudge.displacement_m.x = 0.05
    assert ros.call(fault, nudge).success
    moved, _ = ground_truth(ros, helper, "dropped")
    assert moved[0] == pytest.approx(pos[0] + 0.05, abs=2e-3)
    nudge.target = "ghost"
    answer = ros.call(fault, nudge)
    assert not answer.success and "ghost" in answer.message
    answer = ros.call(fault, InjectFault.Request(kind=9))
    assert not answer.success and "kind" in answer.message

    assert ros.call(remove, RemoveObject.Request(name="dropped")).success
    gone = ros.call(remove, RemoveObject.Request(name="dropped"))
    assert not gone.success and "dropped" in gone.message
    poses = ros.call(helper.create_client(GetObjectPoses, "/sim_world/get_object_poses"),
                     GetObjectPoses.Request(names=["dropped"]))
    assert not poses.success and "dropped" in poses.message
    # still serving
    assert ros.call(spawn, SpawnObject.Request(kind="cube", pose=pose)).success


def test_driver_without_a_registered_world_fails_at_start(ros):
    with pytest.raises(ValueError, match="no simulated world 'elsewhere'"):
        RobotDriver(context=ros.context,
                    parameter_overrides=[Parameter("world_name", value="elsewhere")])
    make_world(ros, world_name="cell")
    with pytest.raises(ValueError, match="already registered"):
        SimWorldNode(context=ros.context, parameter_overrides=sim_params(scene=scene_yaml()))


def test_real_time_factor_bounds_sim_time_and_bad_parameters_stop_the_node(ros, tmp_path):
    scene_file = tmp_path / "scene.yaml"
    scene_file.write_text(scene_yaml(cubes=2))
    world = make_world(ros, scene=str(scene_file), real_time_factor=2.0, steps_per_tick=6)
    assert world.world.object_names.count("cube_1") == 1  # the scene came from the file
    helper = ros.node("helper")
    clocks: list[int] = []
    helper.create_subscription(Clock, "/clock", lambda m: clocks.append(ns_from_stamp(m.clock)),
                               10)
    assert ros.spin_until(lambda: bool(clocks), 5)
    t0, wall0 = clocks[-1], time.monotonic()
    ros.spin_until(lambda: False, 1.0)
    sim_s = (clocks[-1] - t0) * 1e-9
    wall_s = time.monotonic() - wall0
    # never faster than twice real time (a tick of slack at either end); a loaded machine may
    # be slower
    assert 0.5 * wall_s < sim_s <= 2.0 * wall_s + 2 * 6 / 240 + 1e-9

    for name, value, field in (
        ("scene", "cubes: {count: -1}", "scene"),
        ("scene", "no_such_field: 1", "scene"),
        ("scene", str(tmp_path / "missing.yaml"), "scene"),
        ("steps_per_tick", 0, "steps_per_tick"),
        ("tactile_hand_pose", [0.1, 0.2], "tactile_hand_pose"),
    ):
        with pytest.raises(ValueError, match=field):
            SimWorldNode(context=ros.context, parameter_overrides=sim_params(
                world_name="other", **{name: value}))


def test_tactile_hand_false_leaves_the_parked_hand_out(ros):
    pose = [0.30, 0.45, 0.35, 1.0, 0.0, 0.0, 0.0]
    with_hand = make_world(ros, tactile_hand_pose=pose)
    assert with_hand.hardware.cell.hand is not None
    without = make_world(ros, world_name="other", tactile_hand_pose=pose, tactile_hand=False)
    assert without.hardware.cell.hand is None
    bodies = [pybullet.getNumBodies(physicsClientId=n.world.client_id)
              for n in (with_hand, without)]
    assert bodies[0] == bodies[1] + 1


# --------------------------------------------------------------------------------- robot
def test_move_reaches_the_target_and_the_tool_pose_topic_shows_it(ros):
    make_world(ros)
    make_driver(ros, RobotDriver)
    helper = ros.node("helper")
    poses: list[PoseStamped] = []
    joints: list[JointState] = []
    helper.create_subscription(PoseStamped, "/robot/tool_pose", poses.append, SENSOR_QOS)
    helper.create_subscription(JointState, "/joint_states", joints.append, SENSOR_QOS)
    move = ActionClient(helper, MoveArm, "/robot_driver/move")
    progress: list[float] = []
    target = np.array([0.40, 0.10, 0.30])
    q_target = Rotation.from_euler("xyz", [math.pi, 0.0, 0.4]).as_quat()
    result = run_goal(ros, move, pose_goal(target, q_target, speed=0.4),
                      feedback=lambda fb: progress.append(fb.feedback.progress))
    assert result.code == MoveArm.Result.SUCCEEDED, result.message
    # the move's end ended the tick and the streams published the state right after it (at the
    # result's time, off the 10 Hz grid of the periodic samples)
    end_ns = ns_from_stamp(result.final_pose.header.stamp)
    assert end_ns % 100_000_000 != 0
    assert ros.spin_until(lambda: any(ns_from_stamp(m.header.stamp) == end_ns for m in poses), 2)
    n = len(poses)
    assert ros.spin_until(lambda: len(poses) > n + 2, 5)
    last = poses[-1]
    p = last.pose.position
    reached = np.array([p.x, p.y, p.z])
    o = last.pose.orientation
    assert last.header.frame_id == "world"
    # actuation noise of the trial is below 1 mm sigma; IK is accurate to about 1 mm
    assert np.linalg.norm(reached - target) < 4e-3
    assert quat_angle_deg([o.x, o.y, o.z, o.w], q_target) < 1.5
    assert progress and progress[0] < 0.5 and max(progress) > 0.8
    assert all(b >= a - 1e-6 for a, b in itertools.pairwise(progress))
    assert len(joints[-1].name) == 7 and len(joints[-1].position) == 7

    joint_goal = MoveArm.Goal(mode=MoveArm.Goal.JOINT,
                              joint_positions=[0.2, -0.3, 0.0, -2.2, 0.0, 1.9, 0.7])
    result = run_goal(ros, move, joint_goal)
    assert result.code == MoveArm.Result.SUCCEEDED, result.message
    n = len(joints)
    assert ros.spin_until(lambda: len(joints) > n + 2, 5)
    np.testing.assert_allclose(joints[-1].position, joint_goal.joint_positions, atol=2e-3)


def test_angular_speed_sets_the_peak_rotation_speed_of_a_cartesian_move(ros):
    world = make_world(ros)
    make_driver(ros, RobotDriver, default_angular_speed_rad_s=1.0)
    move = ActionClient(ros.node("helper"), MoveArm, "/robot_driver/move")
    position = [0.40, 0.0, 0.30]
    assert run_goal(ros, move, pose_goal(position)).code == MoveArm.Result.SUCCEEDED
    durations = {}
    for yaw, angular_speed in ((math.pi / 2, 0.0), (0.0, 3.0)):
        q = Rotation.from_euler("xyz", [math.pi, 0.0, yaw]).as_quat()
        start = world.physics.time_s
        r = run_goal(ros, move, pose_goal(position, q, angular_speed=angular_speed))
        assert r.code == MoveArm.Result.SUCCEEDED, r.message
        durations[angular_speed] = world.physics.time_s - start
    # a quarter turn in place: the quintic profile takes 1.875 * angle / peak speed, plus the
    # settling and a tick or two of ROS round trips
    turn_s = 1.875 * (math.pi / 2)
    assert turn_s < durations[0.0] < turn_s + 0.6
    assert turn_s / 3.0 < durations[3.0] < turn_s / 3.0 + 0.6
    r = run_goal(ros, move, pose_goal(position, angular_speed=-1.0))
    assert r.code == MoveArm.Result.INVALID and "angular_speed" in r.message


def test_bad_and_unreachable_targets_busy_and_cancel(ros):
    make_world(ros)
    make_driver(ros, RobotDriver)
    helper = ros.node("helper")
    move = ActionClient(helper, MoveArm, "/robot_driver/move")
    codes = MoveArm.Result

    r = run_goal(ros, move, pose_goal([math.nan, 0.0, 0.3]))
    assert r.code == codes.INVALID and "position" in r.message
    r = run_goal(ros, move, pose_goal([0.4, 0.0, 0.3], (0.0, 0.0, 0.0, 0.0)))
    assert r.code == codes.INVALID and "orientation" in r.message
    r = run_goal(ros, move, pose_goal([0.4, 0.0, 0.3], frame="panda_link0"))
    assert r.code == codes.INVALID and "frame_id" in r.message
    r = run_goal(ros, move, MoveArm.Goal(mode=MoveArm.Goal.JOINT, joint_positions=[0.0] * 6))
    assert r.code == codes.INVALID and "joint_positions" in r.message
    r = run_goal(ros, move, pose_goal([0.4, 0.0, 0.3], speed=-1.0))
    assert r.code == codes.INVALID and "speed" in r.message
    r = run_goal(ros, move, pose_goal([1.6, 0.0, 0.3]))
    assert r.code == codes.UNREACHABLE, r.message

    # a long move, then a second goal while it runs: BUSY; then cancel the first
    first, first_result = send(ros, move, pose_goal([0.30, 0.30, 0.45], speed=0.05))
    r = run_goal(ros, move, pose_goal([0.4, -0.1, 0.3]))
    assert r.code == codes.BUSY
    cancel = first.cancel_goal_async()
    assert ros.spin_until(cancel.done, 5)
    assert ros.spin_until(first_result.done, 5)
    assert first_result.result().result.code == codes.CANCELED
    # a world reset under a running move ends it (aborted, CANCELED, saying why)
    _, running = send(ros, move, pose_goal([0.30, 0.30, 0.45], speed=0.05))
    reset = helper.create_client(ResetWorld, "/sim_world/reset")
    assert ros.call(reset, ResetWorld.Request(seed=1, randomize=True)).success
    assert ros.spin_until(running.done, 5)
    r = running.result().result
    assert r.code == codes.CANCELED and "reset" in r.message
    # after all that the driver still moves
    r = run_goal(ros, move, pose_goal([0.4, -0.1, 0.3], speed=0.4))
    assert r.code == codes.SUCCEEDED, r.message


def test_reachability_batch(ros):
    make_world(ros)
    make_driver(ros, RobotDriver)
    helper = ros.node("helper")
    client = helper.create_client(CheckReachability, "/robot_driver/check_reachability")
    targets = [[0.45, -0.20, 0.15], [0.50, 0.20, 0.35], [1.60, 0.0, 0.30], [0.0, 0.0, 1.4]]
    request = CheckReachability.Request()
    request.poses.header.frame_id = "world"
    for t in targets:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = t
        pose.orientation.x = 1.0
        pose.orientation.w = 0.0
        request.poses.poses.append(pose)
    answer = ros.call(client, request)
    assert answer.success, answer.message
    assert list(answer.reachable) == [True, True, False, False]
    # the reachable ones are solved to about a millimetre; beyond the 0.87 m reach nothing is
    assert max(answer.position_error_m[:2]) < 1.5e-3
    assert max(answer.orientation_error_rad[:2]) < math.radians(1.0)
    shoulder = np.array([0.0, 0.0, 0.333])
    for t, ok in zip(targets, answer.reachable, strict=True):
        if np.linalg.norm(np.array(t) - shoulder) > 0.92:
            assert not ok

    request.poses.poses[1].position.z = math.nan
    answer = ros.call(client, request)
    assert not answer.success and "poses.poses[1]" in answer.message
    request.poses.poses[1].position.z = 0.3
    request.poses.header.frame_id = "camera"
    answer = ros.call(client, request)
    assert not answer.success and "frame_id" in answer.message
    request.poses.header.frame_id = "world"
    request.poses.poses = []
    answer = ros.call(client, request)
    assert answer.success and list(answer.reachable) == []


# --------------------------------------------------------------------------------- gripper
def test_grasp_the_cube_lift_it_and_object_held(ros):
    make_world(ros)
    make_driver(ros, RobotDriver)
    make_driver(ros, GripperDriver)
    helper = ros.node("helper")
    move = ActionClient(helper, MoveArm, "/robot_driver/move")
    grip = ActionClient(helper, GripperCommand, "/gripper_driver/command")
    states: list[GripperState] = []
    helper.create_subscription(GripperState, "/gripper/state", states.append, SENSOR_QOS)
    cube0, _ = ground_truth(ros, helper, "cube_0")
    r = run_goal(ros, grip, GripperCommand.Goal(command=GripperCommand.Goal.OPEN))
    assert r.code == GripperCommand.Result.SUCCEEDED and r.gap_m > 0.075 and not r.object_held
    for dz, speed in ((0.10, 0.5), (0.004, 0.2)):
        r = run_goal(ros, move, pose_goal(cube0 + np.array([0, 0, dz]), speed=speed))
        assert r.code == MoveArm.Result.SUCCEEDED, r.message
    r = run_goal(ros, grip, GripperCommand.Goal(command=GripperCommand.Goal.CLOSE, force=20.0))
    assert r.code == GripperCommand.Result.SUCCEEDED, r.message
    # the fingers stop on the cube: the gap is its size (within the contact penetration)
    assert r.object_held and r.gap_m == pytest.approx(0.05, abs=2.5e-3)
    assert r.effort > 5.0
    r = run_goal(ros, move, pose_goal(cube0 + np.array([0, 0, 0.15]), speed=0.3))
    assert r.code == MoveArm.Result.SUCCEEDED, r.message
    lifted, _ = ground_truth(ros, helper, "cube_0")
    assert lifted[2] - cube0[2] == pytest.approx(0.146, abs=6e-3)
    n = len(states)
    assert ros.spin_until(lambda: len(states) > n + 2, 5)
    assert states[-1].object_held and not states[-1].busy

    # open (the cube drops), close on nothing: not held, fingers shut
    r = run_goal(ros, grip, GripperCommand.Goal(command=GripperCommand.Goal.OPEN))
    assert r.code == GripperCommand.Result.SUCCEEDED and not r.object_held
    r = run_goal(ros, grip, GripperCommand.Goal(command=GripperCommand.Goal.CLOSE))
    assert r.code == GripperCommand.Result.SUCCEEDED
    assert not r.object_held and r.gap_m < 0.004
    dropped, _ = ground_truth(ros, helper, "cube_0")
    assert dropped[2] < 0.06


def test_gripper_fault_looks_like_a_silent_failure_and_bad_goals_are_invalid(ros):
    make_world(ros)
    make_driver(ros, GripperDriver)
    helper = ros.node("helper")
    grip = ActionClient(helper, GripperCommand, "/gripper_driver/command")
    fault = helper.create_client(InjectFault, "/sim_world/inject_fault")
    Goal, Result = GripperCommand.Goal, GripperCommand.Result

    r = run_goal(ros, grip, Goal(command=Goal.CLOSE, width_m=math.nan))
    assert r.code == Result.INVALID and "width_m" in r.message
    r = run_goal(ros, grip, Goal(command=Goal.CLOSE, force=500.0))
    assert r.code == Result.INVALID and "force" in r.message
    r = run_goal(ros, grip, Goal(command=7))
    assert r.code == Result.INVALID and "command" in r.message

    opened = run_goal(ros, grip, Goal(command=Goal.OPEN))
    assert opened.code == Result.SUCCEEDED
    assert ros.call(fault, InjectFault.Request(kind=InjectFault.Request.GRIPPER_IGNORE,
                                               count=1)).success
    ignored = run_goal(ros, grip, Goal(command=Goal.CLOSE))
    # acknowledged and "succeeded", but nothing moved: only the gap tells
    assert ignored.code == Result.SUCCEEDED and "ignored" not in ignored.message
    assert ignored.gap_m == pytest.approx(opened.gap_m, abs=5e-4)
    assert not ignored.object_held
    closed = run_goal(ros, grip, Goal(command=Goal.CLOSE))
    assert closed.code == Result.SUCCEEDED and closed.gap_m < 0.004


# --------------------------------------------------------------------------------- cameras
def cube_surface_distance(points: np.ndarray, centre, q, half: float) -> np.ndarray:
    """Distance of each point to the surface of a box of half size ``half`` at a pose."""
    local = Rotation.from_quat(q).inv().apply(points - centre)
    a = np.abs(local)
    outside = np.linalg.norm(np.maximum(a - half, 0.0), axis=1)
    inside = np.min(half - a, axis=1)
    return np.where(np.all(a <= half, axis=1), inside, outside)


def test_capture_clouds_lie_on_the_cube_and_a_dropped_frame_is_listed(ros):
    make_world(ros, cameras=SMALL_CAMERAS)
    make_driver(ros, DepthCamera)
    helper = ros.node("helper")
    capture = helper.create_client(CaptureClouds, "/depth_camera/capture")
    fault = helper.create_client(InjectFault, "/sim_world/inject_fault")
    published: dict[str, list[PointCloud2]] = {"cam_a": [], "fused": []}
    for name in published:
        helper.create_subscription(PointCloud2, f"/cameras/{name}/points",
                                   published[name].append, SNAPSHOT_QOS)
    assert ros.spin_until(
        lambda: helper.count_publishers("/cameras/fused/points") > 0, 5)
    answer = ros.call(capture, CaptureClouds.Request())
    assert answer.success, answer.message
    assert list(answer.cameras) == ["cam_a", "cam_b"] and list(answer.dropped) == []
    centre, q = ground_truth(ros, helper, "cube_0")
    half = 0.5 * hidden_params(ros, helper)["object_size_m"]
    for cloud in answer.clouds:
        assert cloud.header.frame_id == "world"
        assert (cloud.height, cloud.width) == (72, 96)
        pts = points_from_cloud(cloud)
        valid = np.isfinite(pts).all(axis=1)
        assert 0 < valid.sum() < len(pts)  # NaN where the ray missed or dropped out
        p = pts[valid]
        near = np.all(np.abs(p - centre) < half + 0.01, axis=1) & (p[:, 2] > 0.004)
        assert near.sum() >= 30
        d = cube_surface_distance(p[near], centre, q, half)
        assert np.percentile(np.abs(d), 90) < 4e-3
    fused = points_from_cloud(answer.fused)
    assert answer.fused.height == 1 and np.isfinite(fused).all()
    n_valid = sum(int(np.isfinite(points_from_cloud(c)).all(axis=1).sum()) for c in answer.clouds)
    assert len(fused) == n_valid
    assert ros.spin_until(lambda: published["cam_a"] and published["fused"], 5)
    assert bytes(published["cam_a"][-1].data) == bytes(answer.clouds[0].data)

    assert ros.call(fault, InjectFault.Request(kind=InjectFault.Request.CAMERA_DROP,
                                               target="cam_b")).success
    dropped = ros.call(capture, CaptureClouds.Request())
    assert dropped.success and list(dropped.dropped) == ["cam_b"]
    assert list(dropped.cameras) == ["cam_a"]
    again = ros.call(capture, CaptureClouds.Request(cameras=["cam_b"], fused_only=True))
    assert again.success and list(again.dropped) == [] and list(again.clouds) == []
    assert again.fused.width > 0
    bad = ros.call(capture, CaptureClouds.Request(cameras=["kinect9"]))
    assert not bad.success and "kinect9" in bad.message
    # a crop box: as many points inside it as the whole views have (up to the noise of a new
    # capture; the core test compares exactly), few outside
    lo, hi = centre - 0.04, centre + 0.04
    box = CaptureClouds.Request(fused_only=True, roi_min=point_from_vector(lo),
                                roi_max=point_from_vector(hi))
    cropped = ros.call(capture, box)
    assert cropped.success, cropped.message
    cropped_pts = points_from_cloud(cropped.fused)
    inside = np.all((cropped_pts >= lo) & (cropped_pts <= hi), axis=1).sum()
    assert inside == pytest.approx(np.all((fused >= lo) & (fused <= hi), axis=1).sum(), rel=0.1)
    assert len(cropped_pts) < 0.2 * len(fused)
    for wrong_min in ((math.nan, lo[1], lo[2]), (hi[0] + 0.01, lo[1], lo[2])):  # NaN, min > max
        wrong = CaptureClouds.Request(roi_min=point_from_vector(wrong_min),
                                      roi_max=point_from_vector(hi))
        bad = ros.call(capture, wrong)
        assert not bad.success and "roi_min/roi_max" in bad.message
    bad = ros.call(fault, InjectFault.Request(kind=InjectFault.Request.CAMERA_DROP,
                                              target="kinect9"))
    assert not bad.success and "kinect9" in bad.message


def test_randomize_draws_a_trials_hidden_parameters_without_moving_anything(ros):
    make_world(ros)
    helper = ros.node("helper")
    randomize = helper.create_client(RandomizeWorld, "/sim_world/randomize")
    infos: list[WorldInfo] = []
    helper.create_subscription(WorldInfo, "/sim/world_info", infos.append, LATCHED_QOS)
    before, _ = ground_truth(ros, helper, "cube_0")
    a = ros.call(randomize, RandomizeWorld.Request(seed=11))
    b = ros.call(randomize, RandomizeWorld.Request(seed=12))
    c = ros.call(randomize, RandomizeWorld.Request(seed=11))
    assert a.success and b.success and c.success
    assert a.hidden_params_json == c.hidden_params_json != b.hidden_params_json
    assert json.loads(a.hidden_params_json)["seed"] == 11
    assert ros.spin_until(lambda: bool(infos) and infos[-1].seed == 11, 5)
    after, _ = ground_truth(ros, helper, "cube_0")
    np.testing.assert_allclose(after, before, atol=1e-4)
    bad = ros.call(randomize, RandomizeWorld.Request(seed=2**63))
    assert not bad.success and "seed" in bad.message


def test_finished_goals_leave_the_status_messages_after_result_timeout_s(ros):
    from action_msgs.msg import GoalStatusArray

    sim = make_world(ros)
    make_driver(ros, GripperDriver, result_timeout_s=1.0)
    helper = ros.node("helper")
    grip = ActionClient(helper, GripperCommand, "/gripper_driver/command")
    statuses: list[GoalStatusArray] = []
    helper.create_subscription(GoalStatusArray, "/gripper_driver/command/_action/status",
                               statuses.append, 10)
    Goal = GripperCommand.Goal

    def goal_ids() -> set[bytes]:
        return {bytes(s.goal_info.goal_id.uuid) for s in statuses[-1].status_list}

    first, _ = send(ros, grip, Goal(command=Goal.CLOSE))
    assert ros.spin_until(lambda: statuses and len(statuses[-1].status_list) == 1
                          and statuses[-1].status_list[0].status == 4, 20)
    finished_ns = sim.physics.time_ns
    assert ros.spin_until(lambda: sim.physics.time_ns > finished_ns + 1_500_000_000, 20)
    last, result = send(ros, grip, Goal(command=Goal.OPEN))
    assert ros.spin_until(result.done, 20)
    assert ros.spin_until(lambda: statuses[-1].status_list
                          and statuses[-1].status_list[-1].status == 4, 20)
    # rclpy's default result_timeout (900 s) would still list the first goal here
    assert goal_ids() == {bytes(last.goal_id.uuid)}
    assert bytes(first.goal_id.uuid) not in goal_ids()


def test_a_stream_nobody_subscribes_to_is_not_built_and_its_schedule_runs_on(ros):
    from regrasp_cell.nodes.sim_hardware import SimRateHook
    from regrasp_cell.sim.cell import build_cell

    cell = build_cell(seed=0)  # stepped by the test only
    world = cell.physics
    node = ros.node("streamer")
    publisher = node.create_publisher(JointState, "/rate_hook_test", SENSOR_QOS)
    built: list[int] = []
    hook = SimRateHook(world, 100_000_000, lambda: built.append(world.time_ns),
                       "rate_hook_test", publisher)
    world.step(240)  # 1 sim s at 10 Hz, nobody listening
    assert built == []
    ros.node("listener").create_subscription(JointState, "/rate_hook_test", lambda _m: None,
                                             SENSOR_QOS)
    assert ros.spin_until(lambda: publisher.get_subscription_count() == 1, 5)
    world.step(240)
    hook.remove()
    cell.close()
    # on the 10 Hz grid it kept while skipping: one call per 0.1 s from 1 s on
    assert built == [1_000_000_000 + k * 100_000_000 for k in range(10)]
