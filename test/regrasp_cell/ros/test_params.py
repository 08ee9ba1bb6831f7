"""Declared parameters: a node refuses parameters it does not declare and values of the wrong
type, naming itself and the parameter, also from a parameter file as `ros2 run` passes it;
runtime parameters change through `ros2 param set` (checked, then applied), the rest refuse."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter as RclParameter

from regrasp_cell.nodes.bag_recorder import BagRecorder, RecorderConfig
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import (
    READ_ONLY_NOTE,
    RUNTIME_NOTE,
    ParameterCheckError,
    config_type_of,
    declare_config,
    param,
    runtime_parameters,
)
from regrasp_cell.ros.registry import NODE_CLASSES, node_class


@dataclass(frozen=True)
class ProbeConfig:
    place_d_mm: float = param(30.0, "a distance")
    trials: int = param(2, "a count")
    campaign: str = param("c", "a name")
    verbose: bool = param(False, "a flag")
    objects: list[str] = param([], "names")
    weights: list[float] = param([1.0], "numbers")


def declared(ros, *args: str) -> ProbeConfig:
    node = ros.add(CellNode("probe", context=ros.context, cli_args=["--ros-args", *args]))
    return declare_config(node, ProbeConfig)


def test_given_values_are_read_and_an_integer_is_taken_as_a_float(ros) -> None:
    config = declared(ros, "-p", "place_d_mm:=12", "-p", "trials:=5", "-p", "objects:=[a, b]",
                      "-p", "weights:=[1, 2]", "-p", "use_sim_time:=false")
    assert config == ProbeConfig(12.0, 5, "c", False, ["a", "b"], [1.0, 2.0])
    assert isinstance(config.place_d_mm, float)


def test_an_unknown_parameter_is_refused_with_node_name_and_a_hint(ros) -> None:
    with pytest.raises(ParameterCheckError,
                       match=r"^probe: unknown parameter 'trails'; did you mean 'trials'\?$"):
        declared(ros, "-p", "trails:=2")


@pytest.mark.parametrize("assignment, message", [
    ("place_d_mm:=abc", r"probe: parameter 'place_d_mm' expects a number .* got 'abc'"),
    ("trials:=2.5", r"probe: parameter 'trials' expects an integer .* got 2.5"),
    ("verbose:=1", r"probe: parameter 'verbose' expects a bool .* got 1"),
    ("objects:=[1, 2]", r"probe: parameter 'objects' expects a list of strings .* got \[1, 2\]"),
    ("campaign:=7", r"probe: parameter 'campaign' expects a string .* got 7"),
])
def test_a_wrong_typed_value_is_refused_naming_node_and_parameter(
        ros, assignment: str, message: str) -> None:
    with pytest.raises(ParameterCheckError, match=message):
        declared(ros, "-p", assignment)


def test_a_parameter_file_as_ros2_run_passes_it_is_checked(ros, tmp_path: Path) -> None:
    file = tmp_path / "p.yaml"
    file.write_text("probe:\n  ros__parameters:\n    objects: []\n    trails: 2\n"
                    "other_node:\n  ros__parameters:\n    anything: 1\n")
    with pytest.raises(ParameterCheckError, match="probe: unknown parameter 'trails'"):
        declared(ros, "--params-file", str(file))
    file.write_text("probe:\n  ros__parameters:\n    objects: []\n    place_d_mm: 7\n")
    assert declared(ros, "--params-file", str(file)).place_d_mm == 7.0


def test_the_bag_recorder_plain_node_refuses_too(ros) -> None:
    with pytest.raises(ParameterCheckError, match="bag_recorder: unknown parameter 'bag_rot'"):
        BagRecorder(context=ros.context, cli_args=["--ros-args", "-p", "bag_rot:=x"])


def test_every_node_executable_names_its_config() -> None:
    assert config_type_of(BagRecorder) is RecorderConfig
    assert config_type_of(Node) is None
    missing = [e for e in NODE_CLASSES if config_type_of(node_class(e)) is None]
    assert missing == ["regrasp_fake_cell"]  # declares no parameters


@pytest.mark.parametrize("content, expected", [
    ("bag_recorder:\n  ros__parameters:\n    trails: 2\n",
     "error: bag_recorder: unknown parameter 'trails'\n"),
    ('bag_recorder:\n  ros__parameters:\n    topics: [1, "x"\n',
     "error: failed to initialize rcl: Couldn't parse params file"),
])
def test_ros2_run_with_a_bad_parameter_file_is_one_line(
        tmp_path: Path, venv_bin: Path, content: str, expected: str) -> None:
    import os
    import subprocess

    file = tmp_path / "p.yaml"
    file.write_text(content)
    done = subprocess.run([str(venv_bin / "bag_recorder"), "--ros-args", "--params-file",
                           str(file)], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[3])})
    assert done.returncode == 2, done.stderr
    assert done.stdout.startswith(expected) and done.stdout.count("\n") == 1, done.stdout
    assert "Traceback" not in done.stderr and ".c:" not in done.stdout


@dataclass(frozen=True)
class LiveConfig:
    period_s: float = param(1.0, "a period", runtime=True)
    verbose: bool = param(False, "a flag", runtime=True)
    name: str = param("c", "a name")

    def __post_init__(self) -> None:
        if not self.period_s > 0:
            raise ValueError(f"parameter 'period_s' must be > 0, got {self.period_s}")


class LiveNode(CellNode):
    """A node that applies its runtime parameters: `applied` lists (old, new) configs."""

    def __init__(self, **kwargs) -> None:
        super().__init__("live", **kwargs)
        self.applied: list[tuple[LiveConfig, LiveConfig]] = []
        self.config = declare_config(self, LiveConfig)

    def apply_runtime_config(self, old: LiveConfig, new: LiveConfig) -> None:
        self.applied.append((old, new))


def set_remotely(ros, node_name: str, *parameters: RclParameter) -> list[SetParametersResult]:
    """Set parameters through the node's set_parameters service, as `ros2 param set` does."""
    client = ros.node("ros2_param").create_client(SetParameters, f"/{node_name}/set_parameters")
    request = SetParameters.Request(parameters=[p.to_parameter_msg() for p in parameters])
    return list(ros.call(client, request).results)


def test_a_runtime_parameter_is_set_checked_and_applied(ros) -> None:
    node = ros.add(LiveNode(context=ros.context))
    [done] = set_remotely(ros, "live", RclParameter("period_s", value=0.25))
    assert done.successful
    assert node.config == LiveConfig(period_s=0.25) and node.get_parameter("period_s").value == 0.25
    assert node.applied == [(LiveConfig(), LiveConfig(period_s=0.25))]
    [bad] = set_remotely(ros, "live", RclParameter("period_s", value=-1.0))
    assert not bad.successful and bad.reason == "parameter 'period_s' must be > 0, got -1.0"
    assert node.config.period_s == 0.25 and node.get_parameter("period_s").value == 0.25
    assert len(node.applied) == 1


def test_a_read_only_parameter_refuses_with_a_message_and_its_description_says_so(ros) -> None:
    node = ros.add(LiveNode(context=ros.context))
    [refused] = set_remotely(ros, "live", RclParameter("name", value="other"))
    assert not refused.successful and "read-only" in refused.reason
    assert node.config.name == "c" and not node.applied
    name, period = node.describe_parameters(["name", "period_s"])
    assert name.read_only and name.description == "a name" + READ_ONLY_NOTE
    assert not period.read_only and period.description == "a period" + RUNTIME_NOTE


def test_a_node_that_does_not_apply_runtime_parameters_refuses_them(ros) -> None:
    node = ros.add(CellNode("inert", context=ros.context))
    config = declare_config(node, LiveConfig)
    [refused] = set_remotely(ros, "inert", RclParameter("verbose", value=True))
    assert not refused.successful and refused.reason == "inert does not apply verbose at run time"
    assert node.get_parameter("verbose").value is False and not config.verbose


def test_the_runtime_parameters_of_runner_recorder_sim_world_and_servers() -> None:
    from regrasp_cell.campaign.config import CampaignConfig
    from regrasp_cell.nodes.grasp_density_server import GraspDensityServerConfig
    from regrasp_cell.nodes.pose_estimator import PoseEstimatorNodeConfig
    from regrasp_cell.nodes.regrasp_model_server import ModelServerConfig
    from regrasp_cell.nodes.sim_world import SimWorldConfig

    assert runtime_parameters(CampaignConfig) == {"status_period_s", "show_progress"}
    assert runtime_parameters(RecorderConfig) == {"discovery_period_s", "close_delay_s"}
    assert runtime_parameters(SimWorldConfig) == {
        "fault_camera_drop_per_frame", "fault_gripper_ignore_per_command",
        "fault_nudge_per_trial", "fault_slow_driver_per_command",
        "fault_dropped_message_per_message"}
    assert runtime_parameters(PoseEstimatorNodeConfig) == {"max_cloud_points"}
    assert runtime_parameters(ModelServerConfig) == {
        "max_batch", "max_grid_size", "max_samples", "max_grid_cells", "max_sample_draws",
        "inline_rows", "rows_per_step"}
    assert runtime_parameters(GraspDensityServerConfig) == {
        "max_samples", "max_queries", "max_cloud_points"}


def test_the_recorder_follows_a_new_close_delay(ros, tmp_path: Path) -> None:
    recorder = ros.add(BagRecorder(context=ros.context, parameter_overrides=[
        RclParameter("bag_root", value=str(tmp_path))]))
    [done] = set_remotely(ros, "bag_recorder", RclParameter("close_delay_s", value=0.3))
    assert done.successful and recorder.config.close_delay_s == 0.3
    periods = [t.timer_period_ns for t in recorder._timers_of_config]
    assert periods == [200_000_000, 150_000_000]
    [bad] = set_remotely(ros, "bag_recorder", RclParameter("close_delay_s", value=0.0))
    assert not bad.successful and "close_delay_s" in bad.reason
    [read_only] = set_remotely(ros, "bag_recorder", RclParameter("bag_root", value="/tmp"))
    assert not read_only.successful and "read-only" in read_only.reason
