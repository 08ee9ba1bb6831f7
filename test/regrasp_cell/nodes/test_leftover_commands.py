"""A runner killed in the middle of a command leaves it running on the driver; the next runner's
start (RunnerSteps._settle_leftover_goals) cancels it and then commands at once.

For each kind of command (arm move, gripper close, tactile-hand move) a client process sends a
long command (tens of sim seconds, the sim bounded to real time) and is SIGKILLed while the
driver runs it; the references are the hardware itself: stopped short of the killed command's
target, and the next command succeeding right after the settle.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml
from rclpy.action import ActionClient
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.action import GripperCommand, MoveArm, TactileHandCommand

from regrasp_cell.nodes.gripper_driver import GripperDriver
from regrasp_cell.nodes.robot_driver import RobotDriver
from regrasp_cell.nodes.sim_world import SimWorldNode
from regrasp_cell.nodes.tactile_hand_driver import TactileHandDriver
from regrasp_cell.ros import steps

pytestmark = pytest.mark.ros

SIM = [Parameter("use_sim_time", value=True)]
HAND_POSE = [0.30, 0.45, 0.35, 1.0, 0.0, 0.0, 0.0]
FAR_ARM = (0.30, 0.30, 0.45)
FAR_HAND = (0.30, 0.25, 0.35)
CLOSING_GAP_M = 0.075  # below the open gap (0.08 m): the killed close has the fingers moving

# the killed runner: sends one long command to (x, y, z) and spins until SIGKILLed
KILLED_RUNNER = """
import sys
import rclpy
from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.action import GripperCommand, MoveArm, TactileHandCommand

kind, target = sys.argv[1], [float(v) for v in sys.argv[2:]]
rclpy.init()
node = Node("killed_runner", parameter_overrides=[Parameter("use_sim_time", value=True)])
if kind == "gripper":
    client = ActionClient(node, GripperCommand, "/gripper_driver/command")
    goal = GripperCommand.Goal(command=GripperCommand.Goal.CLOSE, width_m=0.0, speed_m_s=0.005)
else:
    if kind == "arm":
        client = ActionClient(node, MoveArm, "/robot_driver/move")
        goal = MoveArm.Goal(mode=MoveArm.Goal.CARTESIAN, speed=0.01, linear=True, timeout_s=120.0)
    else:
        client = ActionClient(node, TactileHandCommand, "/tactile_hand_driver/command")
        goal = TactileHandCommand.Goal(command=TactileHandCommand.Goal.MOVE, speed_m_s=0.005,
                                       timeout_s=120.0)
    goal.target_pose.header.frame_id = "world"
    p, q = goal.target_pose.pose.position, goal.target_pose.pose.orientation
    p.x, p.y, p.z = target
    q.x, q.y, q.z, q.w = 1.0, 0.0, 0.0, 0.0
client.wait_for_server()
client.send_goal_async(goal)
rclpy.spin(node)
"""


class Runner(steps.RunnerSteps, Node):
    """The start of a restarted runner: the shared steps on a fresh node."""

    def __init__(self, **kwargs) -> None:
        super().__init__("resumed_runner", **kwargs)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)


def _cell(ros, kind: str):
    """sim_world (at most real time, so the killed command outlasts the restart by far) and
    the driver of `kind`; returns the driver."""
    scene = yaml.safe_dump({"cameras": [], "cubes": {"count": 0}})
    extra = [Parameter("tactile_hand_pose", value=HAND_POSE)] if kind == "hand" else []
    ros.add(SimWorldNode(context=ros.context, parameter_overrides=[
        *SIM, Parameter("scene", value=scene), Parameter("steps_per_tick", value=24),
        Parameter("real_time_factor", value=1.0), *extra]))
    cls = {"arm": RobotDriver, "gripper": GripperDriver, "hand": TactileHandDriver}[kind]
    driver = ros.add(cls(context=ros.context, parameter_overrides=SIM))
    if kind == "gripper":
        driver.gripper.timeout_s = 60.0  # the sim hand's 3 s limit would end the slow close
    return driver


def _busy(driver, kind: str) -> bool:
    return {"arm": lambda: driver.arm.busy,
            "gripper": lambda: driver.gripper.busy and driver.gripper.gap_m() < CLOSING_GAP_M,
            "hand": lambda: driver.hand.is_moving}[kind]()


def _kill_mid_command(ros, driver, kind: str) -> None:
    target = {"arm": FAR_ARM, "gripper": (), "hand": FAR_HAND}[kind]
    proc = subprocess.Popen([sys.executable, "-c", KILLED_RUNNER, kind, *map(str, target)],
                            stderr=subprocess.PIPE, text=True)
    try:
        started = ros.spin_until(lambda: _busy(driver, kind), 30)
    finally:
        proc.kill()
        _, errors = proc.communicate(timeout=10)
    assert started, errors[-3000:]
    assert _busy(driver, kind)  # the driver runs the dead runner's command on


@pytest.mark.parametrize("kind", ["arm", "gripper", "hand"])
@pytest.mark.timeout(120)
def test_a_killed_runners_command_is_canceled_at_the_next_start(ros, kind):
    driver = _cell(ros, kind)
    _kill_mid_command(ros, driver, kind)
    runner = ros.add(Runner(context=ros.context, parameter_overrides=SIM))
    group = ReentrantCallbackGroup()
    action, name = {"arm": (MoveArm, "/robot_driver/move"),
                    "gripper": (GripperCommand, "/gripper_driver/command"),
                    "hand": (TactileHandCommand, "/tactile_hand_driver/command")}[kind]
    client = ActionClient(runner, action, name, callback_group=group)
    settled = ros.run(runner._settle_leftover_goals({name: client}, 5.0, ready_timeout_s=10.0),
                      timeout_s=30.0)
    assert settled is None, settled
    # stopped where it was, far short of the killed command's target
    if kind == "arm":
        assert not driver.arm.busy
        position, _ = driver.arm.tool_pose()
        assert np.linalg.norm(position - np.asarray(FAR_ARM)) > 0.1
    elif kind == "gripper":
        # the close no longer narrows the gap (uncanceled: 1.5 mm in these 2 sim s)
        gap, since_ns = driver.gripper.gap_m(), runner.get_clock().now().nanoseconds
        assert ros.spin_until(lambda: runner.get_clock().now().nanoseconds > since_ns + 2e9, 10)
        assert gap > 0.03 and abs(driver.gripper.gap_m() - gap) < 2e-4
    else:
        assert not driver.hand.is_moving
        assert np.linalg.norm(driver.hand.pose()[0] - np.asarray(FAR_HAND)) > 0.1
    # the next command is taken at once: for the arm a move to where it stopped
    goal, ok = {
        "arm": lambda: (MoveArm.Goal(mode=MoveArm.Goal.JOINT,
                                     joint_positions=driver.arm.joint_positions().tolist()),
                        MoveArm.Result.SUCCEEDED),
        "gripper": lambda: (GripperCommand.Goal(command=GripperCommand.Goal.OPEN),
                            GripperCommand.Result.SUCCEEDED),
        "hand": lambda: (TactileHandCommand.Goal(command=TactileHandCommand.Goal.OPEN),
                         TactileHandCommand.Result.SUCCEEDED),
    }[kind]()
    result = ros.run(runner._action_result(client, goal, "next command", 20.0,
                                           goal_timeout_s=5.0), timeout_s=30.0)
    assert result.code == ok, result.message
