"""`cell`: start a configured set of nodes in one process (one executor) or one process each.

A cell file (`config/<cell>.cell.yaml`) names the nodes and the parameter files:

    cell: demo
    nodes:
      - executable: demo_campaign
        required: true          # the cell stops when this node finishes
      - executable: bag_recorder
      - executable: robot_driver
        group: sim              # with --processes, nodes of one group share a process
    parameters: [demo.yaml]     # ROS parameter files, relative to the cell file

Simulated drivers share their simulator's process, the way simulator plugins do: give them the
group of their `sim_world` node.

Before any node starts, every node's parameters (its sections of the parameter files and its
`--set` overrides) are checked against the parameters its node declares (`ros.params`): an
unknown parameter, a section or `--set` naming no node of the cell, a value of the wrong type
or a malformed YAML file stops the command with a one-line error naming node and parameter.

The cell holds a lease on its DDS domain (`ros.domains`) while it runs, so a second cell
started on the same domain of this host is refused instead of answering the first one's
requests; `--domain auto` takes a free domain. `--shards N` runs the campaign as N cells under
Ray (`regrasp_cell.shards`).

The launch files in launch/ start the same executables with the same files on a full ROS 2
install.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from regrasp_cell.ros.domains import (
    DOMAIN_ENV,
    DomainLease,
    NoFreeDomain,
    held_by_parent,
    lease_domain,
    lease_exact,
)
from regrasp_cell.ros.params import (
    DeclaredParameter,
    ParameterCheckError,
    check_names,
    check_value,
    config_type_of,
    declared_parameters,
)

SOURCE_CONFIG = Path(__file__).resolve().parents[2] / "config"
SHUTDOWN_GRACE_S = 10.0
ROS_PARAMETERS = "ros__parameters"
DDS_PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"
DDS_PROFILE_FILE = "fastdds.xml"
WILDCARD_SECTIONS = frozenset({"/**", "**"})


@dataclass(frozen=True)
class NodeSpec:
    executable: str
    name: str
    required: bool
    group: str


@dataclass(frozen=True)
class CellSpec:
    cell: str
    nodes: tuple[NodeSpec, ...]
    parameter_files: tuple[Path, ...]
    path: Path


LIVE_VIEW = NodeSpec(executable="live_view", name="live_view", required=False, group="live_view")
"""The node `--foxglove` adds (regrasp_cell.nodes.live_view)."""


def config_dirs() -> list[Path]:
    """Where cell and parameter files are looked up: the source tree, then the install."""
    return [SOURCE_CONFIG, Path(sys.prefix) / "share" / "regrasp_cell" / "config"]


def dds_profile(spec: CellSpec) -> Path:
    """The cell's Fast DDS participant profile: DDS_PROFILE_FILE beside its cell file, else the
    package's (a 2 s lease, so a killed process leaves the DDS graph in about 2 wall s instead
    of 20). A lab's own cell file in a folder of its own gets the package's profile."""
    for folder in (spec.path.parent, *config_dirs()):
        if (folder / DDS_PROFILE_FILE).is_file():
            return folder / DDS_PROFILE_FILE
    raise ValueError(f"no {DDS_PROFILE_FILE} beside {spec.path} or in the package's config")


def find_cell_file(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.suffix in {".yaml", ".yml"} and path.exists():
        return path
    for folder in config_dirs():
        candidate = folder / f"{name_or_path}.cell.yaml"
        if candidate.exists():
            return candidate
    raise ValueError(f"no cell file {name_or_path!r} (looked for <name>.cell.yaml in config/)")


def read_yaml(path: Path) -> Any:
    """A YAML file's content; ValueError with the file, line and problem when it is malformed."""
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(error, "problem", None) or type(error).__name__
        raise ValueError(f"{path}{where}: malformed YAML: {problem}") from None
    except OSError as error:
        raise ValueError(f"{path}: {error.strerror}") from None


def load_cell(path: Path) -> CellSpec:
    """Parse and check a cell file; ValueError names what is wrong."""
    data = read_yaml(path) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping with 'nodes' and 'parameters'")
    if not isinstance(data.get("nodes"), list) or not data["nodes"]:
        raise ValueError(f"{path}: 'nodes' must be a non-empty list")
    nodes = []
    for entry in data["nodes"]:
        entry = {"executable": entry} if isinstance(entry, str) else dict(entry)
        if "executable" not in entry:
            raise ValueError(f"{path}: every node needs an 'executable'")
        name = entry.get("name", entry["executable"])
        nodes.append(
            NodeSpec(
                executable=entry["executable"],
                name=name,
                required=bool(entry.get("required", False)),
                group=str(entry.get("group", name)),
            )
        )
    files = []
    for name in data.get("parameters", []):
        file = (path.parent / name).resolve()
        if not file.exists():
            raise ValueError(f"{path}: parameter file {name} not found")
        files.append(file)
    return CellSpec(data.get("cell", path.stem), tuple(nodes), tuple(files), path.resolve())


def _flatten(section: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested parameter names joined with dots, as ROS 2 reads them from a file."""
    flat: dict[str, Any] = {}
    for key, value in section.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def _declared(executable: str) -> dict[str, DeclaredParameter]:
    from regrasp_cell.ros.registry import node_class

    config = config_type_of(node_class(executable))
    return {} if config is None else declared_parameters(config)


def _check(where: str, node: str, declared: dict[str, DeclaredParameter],
           values: dict[str, Any]) -> dict[str, Any]:
    try:
        check_names(node, values, declared)
        return {k: check_value(node, declared[k], v) if k in declared else v
                for k, v in values.items()}
    except ParameterCheckError as error:
        raise ValueError(f"{where}: {error}") from None


def _set_value(declared: DeclaredParameter | None, text: str) -> Any:
    """A `--set` value: the text itself for a string parameter, else read as YAML (as ROS 2
    reads `-p name:=value`)."""
    if declared is not None and declared.item_type is None and isinstance(declared.default, str):
        return text
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _ros_literal(value: Any) -> str:
    """A checked value as ROS 2 reads it back from `-p name:=value` (YAML, strings quoted)."""
    if isinstance(value, list):
        return "[" + ", ".join(map(_ros_literal, value)) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, float) and not math.isfinite(value):
        return ".nan" if math.isnan(value) else ("-.inf" if value < 0 else ".inf")
    return repr(value)


def check_parameters(spec: CellSpec, overrides: list[str]) -> list[str]:
    """Check every node's parameters before any node starts; the overrides with values written
    as the declared type (an integer given for a float parameter as a float).

    A parameter file section names a node of the cell, a node executable of another cell (the
    files are shared) or every node (`/**`); its parameters and each `--set NODE.PARAM=VALUE`
    must be declared by that node with the value's type. ValueError names file or `--set`,
    node and parameter."""
    from regrasp_cell.ros.registry import NODE_CLASSES

    executables = {n.name: n.executable for n in spec.nodes}
    declared = {name: _declared(executable) for name, executable in executables.items()}
    for file in spec.parameter_files:
        data = read_yaml(file) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{file}: expected a mapping of node names to sections")
        for section, body in data.items():
            node = str(section).lstrip("/") if section not in WILDCARD_SECTIONS else section
            if not isinstance(body, dict) or not isinstance(body.get(ROS_PARAMETERS), dict):
                raise ValueError(f"{file}: section {section!r} needs a '{ROS_PARAMETERS}' mapping")
            values = _flatten(body[ROS_PARAMETERS])
            for name, value in values.items():
                if isinstance(value, list) and len({type(v) for v in value}) > 1:
                    raise ValueError(f"{file}: {node}: parameter {name!r} mixes types in "
                                     f"{value!r} (ROS 2 wants one type: write 1.0, not 1)")
            if node in WILDCARD_SECTIONS:
                for name in declared:
                    _check(str(file), name, declared[name], values)
            elif node in declared:
                _check(str(file), node, declared[node], values)
            elif node in NODE_CLASSES:
                _check(str(file), node, _declared(node), values)
            else:
                raise ValueError(
                    f"{file}: section {section!r} names no node of cell {spec.cell} "
                    f"({', '.join(declared)}) nor a node executable")
    checked = []
    for item in overrides:
        target, assignment = item.split(".", 1)
        name, text = assignment.split("=", 1)
        if target not in declared:
            raise ValueError(f"--set {item}: cell {spec.cell} has no node {target!r} "
                             f"(nodes: {', '.join(declared)})")
        typed = _check(f"--set {item}", target, declared[target],
                       {name: _set_value(declared[target].get(name), text)})[name]
        checked.append(f"{target}.{name}={_ros_literal(typed)}")
    return checked


def node_parameters(spec: CellSpec, node_name: str, overrides: list[str]) -> dict[str, Any]:
    """The parameter values node `node_name` starts with, from its declared defaults, the
    parameter files (in order: `/**`, then its executable's section, then its own) and the
    checked `--set` overrides (from `check_parameters`)."""
    node = next((n for n in spec.nodes if n.name == node_name), None)
    if node is None:
        raise ValueError(f"cell {spec.cell} has no node {node_name!r}")
    values = {name: p.default for name, p in _declared(node.executable).items()}
    for file in spec.parameter_files:
        data = read_yaml(file) or {}
        for section in (*WILDCARD_SECTIONS, node.executable, node.name):
            for key in (section, f"/{section}"):
                body = data.get(key)
                if isinstance(body, dict) and isinstance(body.get(ROS_PARAMETERS), dict):
                    values.update(_flatten(body[ROS_PARAMETERS]))
    for item in overrides:
        target, _, assignment = item.partition(".")
        if target == node.name:
            name, text = assignment.split("=", 1)
            values[name] = yaml.safe_load(text)
    return values


def ros_args(spec: CellSpec, node: NodeSpec, overrides: list[str]) -> list[str]:
    """The --ros-args of one node: its name, the cell's parameter files, its overrides."""
    args = ["--ros-args", "-r", f"__node:={node.name}"]
    for file in spec.parameter_files:
        args += ["--params-file", str(file)]
    prefix = f"{node.name}."
    for item in overrides:
        target, _, assignment = item.partition(".")
        if f"{target}." == prefix:
            args += ["-p", assignment.replace("=", ":=", 1)]
    return args


def run_embedded(spec: CellSpec, overrides: list[str]) -> int:
    """All nodes of the cell in this process on one executor (the embedded default)."""
    import rclpy

    from regrasp_cell.ros.main import RCLError, exit_code, init, spin_nodes
    from regrasp_cell.ros.registry import node_class
    from regrasp_cell.ros.services import error_text

    stop = init()
    nodes = []
    try:
        for node in spec.nodes:
            cls = node_class(node.executable)
            nodes.append(cls(cli_args=ros_args(spec, node, overrides)))
    except (ValueError, RCLError) as error:
        print(f"error: {error_text(error)}", file=sys.stderr)
        for created in reversed(nodes):
            created.destroy_node()
        rclpy.shutdown()
        return 2
    spin_nodes(nodes, stop)
    return exit_code(nodes)


def group_command(spec: CellSpec, group: list[NodeSpec], overrides: list[str]) -> list[str]:
    """The command that runs one group: its executable for a lone node, else `cell --group`."""
    if len(group) == 1 and group[0].group == group[0].name:
        node = group[0]
        return [_executable(node.executable), *ros_args(spec, node, overrides)]
    command = [_executable("cell"), str(spec.path), "--group", group[0].group]
    for item in overrides:
        command += ["--set", item]
    return command


def _executable(name: str) -> str:
    local = Path(sys.executable).parent / name
    found = str(local) if local.exists() else shutil.which(name)
    if found is None:
        raise ValueError(f"executable {name!r} not found next to {sys.executable} or on PATH")
    return found


def _ended(code: int) -> str:
    """How a child process ended, for a user: its exit code, or the signal that killed it."""
    if code < 0:
        return f"was killed by {signal.Signals(-code).name}"
    return f"exited with code {code}"


def run_processes(spec: CellSpec, overrides: list[str]) -> int:
    """Each group in its own process; Ctrl-C or SIGTERM stops all; a required one ends the cell."""
    groups: dict[str, list[NodeSpec]] = {}
    for node in spec.nodes:
        groups.setdefault(node.group, []).append(node)
    children = {
        NodeSpec(
            executable=members[0].executable,
            name=name,
            required=any(m.required for m in members),
            group=name,
        ): subprocess.Popen(group_command(spec, members, overrides))
        for name, members in groups.items()
    }
    stopping = False

    def request_stop(signum: int, frame: object) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    exit_code = 0
    while not stopping:
        for node, child in children.items():
            code = child.poll()
            if code is not None and (node.required or code != 0):
                if code != 0 and not exit_code:
                    print(f"error: {node.name} {_ended(code)}; stopping the cell",
                          file=sys.stderr)
                exit_code = exit_code or code
                stopping = True
        if all(child.poll() is not None for child in children.values()):
            break
        time.sleep(0.1)
    for child in children.values():
        if child.poll() is None:
            child.send_signal(signal.SIGINT)
    deadline = time.monotonic() + SHUTDOWN_GRACE_S
    for child in children.values():
        try:
            child.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
    return exit_code


def lease_for_cell(choice: str | None) -> DomainLease:
    """The lease of the domain a cell runs on: `choice` ("auto": any free one of the lease
    range; an id), else $ROS_DOMAIN_ID, else 0. NoFreeDomain when it is held on this host."""
    if choice == "auto":
        return lease_domain()
    text = choice if choice is not None else os.environ.get(DOMAIN_ENV, "0")
    try:
        domain_id = int(text)
    except ValueError:
        raise ValueError(f"--domain wants a domain id or auto, got {text!r}") from None
    try:
        return lease_exact(domain_id)
    except NoFreeDomain as error:
        raise NoFreeDomain(f"{error}: set ROS_DOMAIN_ID to another id or use --domain auto"
                           ) from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cell", description=__doc__.splitlines()[0])
    parser.add_argument("cell", help="cell name (config/<name>.cell.yaml) or a cell file path")
    parser.add_argument(
        "--processes", action="store_true", help="one process per node instead of one in all"
    )
    parser.add_argument(
        "--group", help="run only the nodes of this group, in this process (used by --processes)"
    )
    parser.add_argument(
        "--foxglove", action="store_true",
        help="also stream the cell live to Foxglove (live_view: ws://127.0.0.1:8765)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NODE.PARAM=VALUE",
        help="override a parameter of one node (repeatable)",
    )
    parser.add_argument(
        "--domain", metavar="ID|auto",
        help="DDS domain to run on (default: $ROS_DOMAIN_ID, else 0); auto: a free one")
    parser.add_argument(
        "--shards", metavar="N|auto",
        help="run the campaign as N cells under Ray (auto: one per CPU of the Ray cluster)")
    parser.add_argument(
        "--ray-address", metavar="ADDRESS", default=os.environ.get("RAY_ADDRESS"),
        help="with --shards: the Ray cluster to run on (default: $RAY_ADDRESS, else a local "
             "Ray this command starts)")
    parser.add_argument(
        "--shared-bag-root", action="store_true",
        help="with --shards: every Ray node sees the bag root (a shared filesystem), so shards "
             "write in place instead of sending each finished bag to the head")
    args = parser.parse_args(argv)
    try:
        spec = load_cell(find_cell_file(args.cell))
        if args.group is not None:
            members = tuple(n for n in spec.nodes if n.group == args.group)
            if not members:
                raise ValueError(f"cell {spec.cell} has no group {args.group!r}")
            spec = CellSpec(spec.cell, members, spec.parameter_files, spec.path)
        if args.foxglove and args.group is None:
            spec = CellSpec(spec.cell, (*spec.nodes, LIVE_VIEW), spec.parameter_files, spec.path)
        for item in args.set:
            if "." not in item.split("=", 1)[0] or "=" not in item:
                raise ValueError(f"--set wants NODE.PARAM=VALUE, got {item!r}")
        overrides = args.set if args.group is not None else check_parameters(spec, args.set)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    os.environ.setdefault(DDS_PROFILE_ENV, str(dds_profile(spec)))
    if args.shards is not None and args.group is None:
        from regrasp_cell.shards import ShardedCampaign

        try:
            sharded = ShardedCampaign.prepare(spec, args.set, args.shards, args.ray_address,
                                              shared_bag_root=args.shared_bag_root)
        except ValueError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        return sharded.run()
    lease = None
    if args.group is None and not held_by_parent():
        try:
            lease = lease_for_cell(args.domain)
        except (ValueError, NoFreeDomain) as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        os.environ.update(lease.environment())
    run = run_processes if args.processes and args.group is None else run_embedded
    try:
        return run(spec, overrides)
    finally:
        if lease is not None:
            lease.release()


if __name__ == "__main__":
    sys.exit(main())
