"""Every cell's launch file starts what `cell CELL --processes` starts: the same processes with
the same parameter files, and a required process that exits ends both.

The launch packages are not on the package index: `cell_processes` (the description as data) is
compared with the commands `cell` starts, and the launch actions are built against stand-ins
of launch and launch_ros that keep their arguments."""

from __future__ import annotations

import importlib.util
import signal
import sys
import types
from pathlib import Path

import pytest

from regrasp_cell.ros import cell as cell_module

REPO = Path(__file__).resolve().parents[2]
LAUNCH = REPO / "launch"
CELL_FILES = sorted((REPO / "config").glob("*.cell.yaml"))


def load(path: Path) -> types.ModuleType:
    """A launch folder file as a module (registered: dataclasses look their module up)."""
    name = path.name.removesuffix(".py").replace(".", "_")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


cell_launch = load(LAUNCH / "cell_launch.py")


def cell_name(path: Path) -> str:
    return path.name.removesuffix(".cell.yaml")


class FinishedChild:
    """A `subprocess.Popen` stand-in for a process that has already exited 0."""

    def __init__(self, command: list[str]) -> None:
        self.command = command

    def poll(self) -> int:
        return 0

    def wait(self, timeout: float | None = None) -> int:
        return 0

    def send_signal(self, signum: int) -> None:
        raise AssertionError("a finished child is not signalled")


def started_by_cell(cell_file: Path, monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    """The commands `cell --processes` starts for a cell file, executables by name."""
    started: list[FinishedChild] = []

    def popen(command: list[str]) -> FinishedChild:
        started.append(FinishedChild(command))
        return started[-1]

    monkeypatch.setattr(cell_module.subprocess, "Popen", popen)
    monkeypatch.setattr(cell_module, "_executable", lambda name: f"/bin/of/{name}")
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        assert cell_module.run_processes(cell_module.load_cell(cell_file), []) == 0
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
    return [[Path(c.command[0]).name, *c.command[1:]] for c in started]


def test_every_cell_file_has_a_launch_file_of_that_cell() -> None:
    assert len(CELL_FILES) >= 8
    launch_files = {p.name for p in LAUNCH.glob("*.launch.py")}
    assert launch_files == {f"{cell_name(p)}.launch.py" for p in CELL_FILES}


@pytest.mark.parametrize("cell_file", CELL_FILES, ids=cell_name)
def test_the_description_starts_what_cell_starts(cell_file: Path, monkeypatch) -> None:
    processes = cell_launch.cell_processes(cell_file)
    assert [p.command() for p in processes] == started_by_cell(cell_file, monkeypatch)
    spec = cell_module.load_cell(cell_file)
    required_groups = {n.group for n in spec.nodes if n.required}
    assert {p.group for p in processes if p.required} == required_groups
    assert all(p.parameter_files == spec.parameter_files for p in processes)


def test_the_sim_drivers_share_one_process_and_the_runner_has_its_own() -> None:
    processes = cell_launch.cell_processes(REPO / "config/regrasp.cell.yaml")
    by_group = {p.group: p for p in processes}
    assert list(by_group) == ["sim", "pose_estimator", "bag_recorder", "regrasp_runner"]
    assert by_group["sim"].command() == [
        "cell", str((REPO / "config/regrasp.cell.yaml").resolve()), "--group", "sim"]
    runner = by_group["regrasp_runner"].command()
    assert runner[:4] == ["regrasp_runner", "--ros-args", "-r", "__node:=regrasp_runner"]
    assert runner[4:] == [a for name in ("sim.yaml", "perception.yaml", "regrasp.yaml")
                          for a in ("--params-file", str((REPO / "config" / name).resolve()))]
    assert [p.required for p in processes] == [False, False, False, True]


class Recorded:
    """A launch action stand-in that keeps its arguments."""

    def __init__(self, *args, **kwargs) -> None:
        self.args = args
        self.kwargs = kwargs


@pytest.fixture
def fake_launch(monkeypatch: pytest.MonkeyPatch) -> None:
    """Stand-ins of the launch and launch_ros modules the description imports."""
    names = {
        "launch": ["LaunchDescription"],
        "launch.actions": ["EmitEvent", "ExecuteProcess", "RegisterEventHandler",
                           "SetEnvironmentVariable"],
        "launch.event_handlers": ["OnProcessExit"],
        "launch.events": ["Shutdown"],
        "launch_ros.actions": ["Node"],
        "launch_ros.substitutions": ["ExecutableInPackage"],
    }
    for module_name, classes in {"launch_ros": [], **names}.items():
        module = types.ModuleType(module_name)
        for name in classes:
            setattr(module, name, type(name, (Recorded,), {}))
        monkeypatch.setitem(sys.modules, module_name, module)


@pytest.mark.parametrize("cell_file", CELL_FILES, ids=cell_name)
def test_each_launch_file_builds_its_cells_processes(cell_file: Path, fake_launch,
                                                     monkeypatch) -> None:
    monkeypatch.delenv(cell_module.DDS_PROFILE_ENV, raising=False)
    description = load(LAUNCH / f"{cell_name(cell_file)}.launch.py").generate_launch_description()
    profile, *actions = description.args[0]
    assert (type(profile).__name__, profile.args) == (
        "SetEnvironmentVariable", (cell_module.DDS_PROFILE_ENV, str(REPO / "config/fastdds.xml")))
    processes = cell_launch.cell_processes(cell_file)
    assert len(actions) == 2 * len(processes)
    for process, action, handler in zip(processes, actions[::2], actions[1::2], strict=True):
        if process.node_name is None:
            executable, *rest = action.kwargs["cmd"]
            assert (type(action).__name__, executable.args) == (
                "ExecuteProcess", (cell_launch.CELL_EXECUTABLE, cell_launch.PACKAGE))
            assert rest == process.command()[1:]
        else:
            assert type(action).__name__ == "Node"
            assert (action.kwargs["executable"], action.kwargs["name"]) == (
                process.executable, process.node_name)
            assert action.kwargs["parameters"] == [str(f) for f in process.parameter_files]
        watch = handler.args[0]
        assert watch.kwargs["target_action"] is action
        on_exit = watch.kwargs["on_exit"]
        clean, failed = (types.SimpleNamespace(returncode=code) for code in (0, 1))
        assert len(on_exit(clean, None)) == int(process.required)
        assert len(on_exit(failed, None)) == 1


def test_a_users_dds_profile_is_kept(fake_launch, monkeypatch) -> None:
    monkeypatch.setenv(cell_module.DDS_PROFILE_ENV, "/etc/lab/fastdds.xml")
    description = load(LAUNCH / "regrasp.launch.py").generate_launch_description()
    assert description.args[0][0].args == (cell_module.DDS_PROFILE_ENV, "/etc/lab/fastdds.xml")
