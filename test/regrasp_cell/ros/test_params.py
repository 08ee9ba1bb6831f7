"""Declared parameters: a node refuses parameters it does not declare and values of the wrong
type, naming itself and the parameter, also from a parameter file as `ros2 run` passes it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
from rclpy.node import Node

from regrasp_cell.nodes.bag_recorder import BagRecorder, RecorderConfig
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import ParameterCheckError, config_type_of, declare_config, param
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
