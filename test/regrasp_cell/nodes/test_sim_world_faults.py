"""sim_world's drawn faults over ROS: each one published on /sim/faults, the rates with every
randomize, a slow driver's answer held in wall time, bad rates refused by name."""

from __future__ import annotations

import time

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.action import GripperCommand
from regrasp_cell_interfaces.srv import RandomizeWorld

from regrasp_cell.nodes.gripper_driver import GripperDriver
from regrasp_cell.nodes.sim_world import FAULT_RATES_NAME, FAULTS_TOPIC, SimWorldNode
from regrasp_cell.ros.qos import COMMAND_QOS

pytestmark = pytest.mark.ros


def params(**values) -> list[Parameter]:
    return [Parameter("use_sim_time", value=True)] + [
        Parameter(k, value=v) for k, v in values.items()]


def make_world(ros, **values) -> SimWorldNode:
    values.setdefault("scene", yaml.safe_dump({"cameras": [], "cubes": {"count": 1}}))
    values.setdefault("steps_per_tick", 24)
    values.setdefault("tick_on_demand", False)  # watched from a wall-clock loop (spin_until)
    return ros.add(SimWorldNode(context=ros.context, parameter_overrides=params(**values)))


def listen(ros) -> tuple[object, list[DiagnosticStatus]]:
    helper = ros.node("helper")
    got: list[DiagnosticStatus] = []
    helper.create_subscription(DiagnosticStatus, FAULTS_TOPIC, got.append, COMMAND_QOS)
    return helper, got


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def close_gripper(ros, helper) -> GripperCommand.Result:
    grip = ActionClient(helper, GripperCommand, "/gripper_driver/command")
    assert ros.spin_until(grip.server_is_ready, 10)
    sent = grip.send_goal_async(GripperCommand.Goal(command=GripperCommand.Goal.CLOSE))
    assert ros.spin_until(sent.done, 10) and sent.result().accepted
    result = sent.result().get_result_async()
    assert ros.spin_until(result.done, 20)
    return result.result().result


def test_every_ignored_command_is_published_and_the_rates_come_with_each_randomize(ros):
    make_world(ros, fault_gripper_ignore_per_command=1.0)
    ros.add(GripperDriver(context=ros.context, parameter_overrides=params()))
    helper, got = listen(ros)
    randomize = helper.create_client(RandomizeWorld, "/sim_world/randomize")
    assert ros.call(randomize, RandomizeWorld.Request(seed=21)).success
    assert ros.spin_until(lambda: any(s.name == FAULT_RATES_NAME for s in got), 5)
    rates = next(s for s in got if s.name == FAULT_RATES_NAME)
    assert rates.level == DiagnosticStatus.OK
    assert values(rates)["seed"] == "21"
    assert float(values(rates)["gripper_ignore_per_command"]) == 1.0
    for _ in range(2):
        result = close_gripper(ros, helper)
        assert not result.object_held and result.gap_m > 0.07  # the fingers never moved
    assert ros.spin_until(lambda: sum(s.name == "sim_world/gripper_ignore" for s in got) == 2,
                          5)
    ignored = [s for s in got if s.name == "sim_world/gripper_ignore"]
    assert all(s.level == DiagnosticStatus.WARN for s in ignored)
    assert [values(s)["count"] for s in ignored] == ["1", "2"]
    assert values(ignored[0])["kind"] == "gripper_ignore"
    assert values(ignored[0])["drawn"] == "True"
    stamps = [int(values(s)["sim_stamp_ns"]) for s in ignored]
    assert stamps[1] > stamps[0]  # in the cell clock, which ran through the first command


def test_a_slow_driver_holds_the_answer_in_wall_time_and_is_published(ros):
    delay_s = 0.8
    make_world(ros, fault_slow_driver_per_command=1.0, fault_slow_driver_delay_s=delay_s)
    ros.add(GripperDriver(context=ros.context, parameter_overrides=params()))
    helper, got = listen(ros)
    started = time.monotonic()
    result = close_gripper(ros, helper)
    assert time.monotonic() - started >= delay_s
    assert result.gap_m < 0.004  # the command itself ran as usual
    assert ros.spin_until(lambda: any(s.name == "sim_world/slow_driver" for s in got), 5)


def test_a_rate_outside_0_1_is_refused_naming_the_parameter(ros):
    with pytest.raises(ValueError, match="fault_nudge_per_trial must be a probability"):
        make_world(ros, fault_nudge_per_trial=1.5)


def test_a_fault_rate_set_at_run_time_is_drawn_from_then_on_and_published(ros):
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    world = make_world(ros)
    ros.add(GripperDriver(context=ros.context, parameter_overrides=params()))
    helper, got = listen(ros)
    assert close_gripper(ros, helper).gap_m < 0.07  # no faults: the fingers close
    setter = helper.create_client(SetParameters, "/sim_world/set_parameters")

    def set_rate(value: float):
        return ros.call(setter, SetParameters.Request(parameters=[ParameterMsg(
            name="fault_gripper_ignore_per_command", value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=value))])).results[0]

    refused = set_rate(1.5)
    assert not refused.successful and "gripper_ignore_per_command" in refused.reason
    assert set_rate(1.0).successful
    assert world.world.fault_config.gripper_ignore_per_command == 1.0
    assert ros.spin_until(lambda: any(
        s.name == FAULT_RATES_NAME and values(s)["gripper_ignore_per_command"] == "1.0"
        for s in got), 5)
    assert not any(s.name == "sim_world/gripper_ignore" for s in got)
    close_gripper(ros, helper)  # from now on every command is ignored, and published
    assert ros.spin_until(lambda: any(s.name == "sim_world/gripper_ignore" for s in got), 5)
