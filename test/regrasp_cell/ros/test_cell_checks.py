"""The `cell` command checks every node's parameters before any node starts: each mistake is
one line on stderr naming node and parameter, exit code 2, and nothing recorded."""

from __future__ import annotations

from pathlib import Path

import pytest

from regrasp_cell.ros.cell import (
    DDS_PROFILE_FILE,
    SOURCE_CONFIG,
    check_parameters,
    dds_profile,
    load_cell,
    main,
)

DEMO_PARAMETERS = """\
bag_recorder:
  ros__parameters:
    bag_root: {root}
demo_campaign:
  ros__parameters:
    bag_root: {root}
    trials: 2
{extra}"""


def demo_cell(folder: Path, extra: str = "") -> Path:
    (folder / "demo.yaml").write_text(DEMO_PARAMETERS.format(root=folder / "bags", extra=extra))
    cell = folder / "demo.cell.yaml"
    cell.write_text("cell: demo\nnodes:\n  - bag_recorder\n  - executable: demo_campaign\n"
                    "    required: true\nparameters: [demo.yaml]\n")
    return cell


def refused(capsys: pytest.CaptureFixture[str], cell: Path, *args: str) -> str:
    assert main([str(cell), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: "), err
    assert not (cell.parent / "bags").exists()  # no node started
    return err


@pytest.mark.parametrize("processes", [[], ["--processes"]], ids=["embedded", "processes"])
@pytest.mark.parametrize("setting, expected", [
    ("regrasp_runnr.trials=2", "cell demo has no node 'regrasp_runnr'"),
    ("demo_campaign.trails=2", "demo_campaign: unknown parameter 'trails'; did you mean 'trials'"),
    ("demo_campaign.trials=abc", "demo_campaign: parameter 'trials' expects an integer"),
    ("bag_recorder.close_delay_s=soon", "bag_recorder: parameter 'close_delay_s' expects a number"),
])
def test_a_wrong_set_is_refused_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], processes: list[str],
        setting: str, expected: str) -> None:
    err = refused(capsys, demo_cell(tmp_path), *processes, "--set", setting)
    assert expected in err and f"--set {setting}" in err


@pytest.mark.parametrize("extra, expected", [
    ("    trails: 2\n", "demo.yaml: demo_campaign: unknown parameter 'trails'"),
    ('    noise_m: "abc"\n', "demo.yaml: demo_campaign: parameter 'noise_m' expects a number"),
    ("    seed: [1, 2.5]\n", "demo.yaml: demo_campaign: parameter 'seed' mixes types"),
    ("regrasp_runnr:\n  ros__parameters:\n    trials: 2\n",
     "section 'regrasp_runnr' names no node of cell demo"),
    ("demo_campaign: 3\n", "section 'demo_campaign' needs a 'ros__parameters' mapping"),
    ("    trials: [2\n", "demo.yaml:9: malformed YAML"),
])
def test_a_wrong_parameter_file_is_refused_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: str, expected: str) -> None:
    assert expected in refused(capsys, demo_cell(tmp_path, extra))


def test_a_malformed_cell_file_is_one_line(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    cell = tmp_path / "broken.cell.yaml"
    cell.write_text("nodes: [bag_recorder\n")
    assert "broken.cell.yaml:2: malformed YAML" in refused(capsys, cell)


def test_sections_of_other_cells_nodes_are_checked_not_refused(tmp_path: Path) -> None:
    cell = demo_cell(tmp_path, "pick_demo:\n  ros__parameters:\n    cycles: 3\n")
    with pytest.raises(ValueError, match="pick_demo: unknown parameter 'cycles'"):
        check_parameters(load_cell(cell), [])
    shared = demo_cell(tmp_path, "sim_world:\n  ros__parameters:\n    seed: 4\n")
    assert check_parameters(load_cell(shared), []) == []


def test_set_values_are_passed_as_the_declared_type(tmp_path: Path) -> None:
    spec = load_cell(demo_cell(tmp_path))
    assert check_parameters(spec, [
        "demo_campaign.noise_m=1", "demo_campaign.campaign=2024", "demo_campaign.trials=3",
        "demo_campaign.show_progress=false", "bag_recorder.topics=[/a, /b]",
    ]) == [
        "demo_campaign.noise_m=1.0", "demo_campaign.campaign='2024'", "demo_campaign.trials=3",
        "demo_campaign.show_progress=false", "bag_recorder.topics=['/a', '/b']",
    ]


def test_node_parameters_are_defaults_then_files_then_overrides(tmp_path: Path) -> None:
    from regrasp_cell.ros.cell import find_cell_file, node_parameters

    spec = load_cell(find_cell_file("regrasp"))
    overrides = check_parameters(spec, ["regrasp_runner.trials=12",
                                        "bag_recorder.bag_root=/data/bags"])
    runner = node_parameters(spec, "regrasp_runner", overrides)
    assert runner["trials"] == 12 and runner["shards"] == 1  # --set, then config/regrasp.yaml
    assert runner["clock_stall_s"] == 3.0 and runner["use_sim_time"] is True
    assert node_parameters(spec, "bag_recorder", overrides)["bag_root"] == "/data/bags"
    with pytest.raises(ValueError, match="no node 'nobody'"):
        node_parameters(spec, "nobody", overrides)


def test_a_cell_that_cannot_run_as_shards_is_refused_before_ray_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "cannot run as shards" in refused(capsys, demo_cell(tmp_path), "--shards", "2")
    assert "--shards wants a count >= 1 or auto" in refused(
        capsys, demo_cell(tmp_path), "--shards", "0")


@pytest.mark.parametrize("cell_name", ["grasp_drop", "regrasp_goal"])
def test_a_sequential_protocol_is_refused_as_shards_by_its_config(
        capsys: pytest.CaptureFixture[str], cell_name: str) -> None:
    from regrasp_cell.ros.cell import find_cell_file

    cell = find_cell_file(cell_name)
    assert main([str(cell), "--shards", "2"]) == 2
    err = capsys.readouterr().err
    assert "parameter 'shards' must be 1 (got 2)" in err and "cannot run as shards" in err


def test_a_cell_file_of_its_own_folder_gets_the_packages_dds_profile(tmp_path: Path) -> None:
    spec = load_cell(demo_cell(tmp_path))
    assert dds_profile(spec) == SOURCE_CONFIG / DDS_PROFILE_FILE
    (tmp_path / DDS_PROFILE_FILE).write_text("<profiles/>\n")
    assert dds_profile(spec) == tmp_path / DDS_PROFILE_FILE
