"""The bag root as a boundary: symlinked campaign and trial folders and absolute or `..`
index entries are refused by the recorder and the readers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from regrasp_cell.bagio import (
    BagBoundaryError,
    CampaignRecorder,
    TopicSpec,
    campaign_folder,
    read_campaign,
)
from regrasp_cell.bagio.campaign import INDEX_FILE, trial_bag_name
from regrasp_cell.bagio.reader import bag_folders, iter_campaigns
from regrasp_cell.bagio.trial_router import TrialRouter
from regrasp_cell.bagio.typestore import cell_typestore

STRING = TopicSpec("/note", "std_msgs/msg/String")


def cdr(text: str) -> bytes:
    store = cell_typestore()
    return bytes(store.serialize_cdr(store.types["std_msgs/msg/String"](data=text), STRING.msgtype))


def record(root: Path, campaign: str, trial_ids: range) -> Path:
    recorder = CampaignRecorder(root, campaign)
    for trial in trial_ids:
        recorder.begin_trial(trial, start_ns=trial * 100, seed=trial)
        recorder.write(trial, STRING, trial * 100 + 1, cdr(f"{campaign}:{trial}"))
        recorder.end_trial(trial, "grasped", end_ns=trial * 100 + 99)
    return recorder.folder


@pytest.fixture
def root_and_outside(tmp_path: Path) -> tuple[Path, Path]:
    root, outside = tmp_path / "bags", tmp_path / "elsewhere"
    root.mkdir()
    outside.mkdir()
    return root, outside


def rewrite_index(folder: Path, bags: dict[int, str]) -> None:
    lines = []
    for line in (folder / INDEX_FILE).read_text().splitlines():
        entry = json.loads(line)
        entry["bag"] = bags.get(entry["trial_id"], entry["bag"])
        lines.append(json.dumps(entry))
    (folder / INDEX_FILE).write_text("\n".join(lines) + "\n")


def test_campaign_folder_is_the_resolved_child_of_the_root(tmp_path: Path) -> None:
    link = tmp_path / "root_link"
    (tmp_path / "real").mkdir()
    link.symlink_to(tmp_path / "real")
    assert campaign_folder(link, "c") == (tmp_path / "real" / "c")
    for name in ["", "..", "a/b", "/abs", "../c", ".hidden", "x" * 129]:
        with pytest.raises(BagBoundaryError, match="plain folder name"):
            campaign_folder(tmp_path, name)


def test_recorder_refuses_a_campaign_folder_symlinked_out_of_the_root(
        root_and_outside: tuple[Path, Path]) -> None:
    root, outside = root_and_outside
    (root / "c").symlink_to(outside)
    with pytest.raises(BagBoundaryError, match="outside"):
        CampaignRecorder(root, "c")
    router = TrialRouter(root)
    with pytest.raises(BagBoundaryError, match="outside"):
        router.start("c", 0, 0, 0)
    assert list(outside.iterdir()) == []


def test_recorder_follows_a_symlink_that_stays_in_the_root(
        root_and_outside: tuple[Path, Path]) -> None:
    root, _ = root_and_outside
    (root / "real").mkdir()
    (root / "alias").symlink_to(root / "real")
    assert CampaignRecorder(root, "alias").folder == root / "real"


def test_a_symlinked_trial_folder_is_neither_indexed_nor_read(
        root_and_outside: tuple[Path, Path]) -> None:
    root, outside = root_and_outside
    foreign = record(outside, "foreign", range(1))
    folder = record(root, "c", range(2))
    link = folder / trial_bag_name(2)
    link.symlink_to(foreign / trial_bag_name(0))
    recorder = CampaignRecorder(root, "c")
    assert sorted(recorder.index) == [0, 1]
    assert any("trial_000002" in n and "outside" in n for n in recorder.notes)
    assert link.is_symlink()
    # an index line pointing at the symlink is skipped with a note naming it
    rewrite_index(folder, {1: trial_bag_name(2)})
    read = read_campaign(folder)
    assert [t.trial_id for t in read.trials] == [0]
    assert len(read.skipped) == 1 and "trial_000002" in read.skipped[0]
    assert "outside" in read.skipped[0]


@pytest.mark.parametrize("entry", ["absolute", "../other/trial_000000", "."])
def test_index_entries_leaving_the_campaign_are_skipped(
        root_and_outside: tuple[Path, Path], entry: str) -> None:
    root, outside = root_and_outside
    foreign = record(outside, "foreign", range(1))
    folder = record(root, "c", range(2))
    record(root, "other", range(1))
    bag = str(foreign / trial_bag_name(0)) if entry == "absolute" else entry
    rewrite_index(folder, {1: bag})
    notes: list[str] = []
    read = read_campaign(folder, on_skip=notes.append)
    assert [t.trial_id for t in read.trials] == [0]
    assert notes == read.skipped and len(notes) == 1
    assert "trial 1" in notes[0] and repr(bag) in notes[0]
    with pytest.raises(BagBoundaryError, match="trial 1"):
        bag_folders(folder)


def test_a_symlinked_index_file_is_refused(root_and_outside: tuple[Path, Path]) -> None:
    root, outside = root_and_outside
    foreign = record(outside, "foreign", range(1))
    (root / "c").mkdir()
    (root / "c" / INDEX_FILE).symlink_to(foreign / INDEX_FILE)
    with pytest.raises(BagBoundaryError, match="index"):
        read_campaign(root / "c")
    with pytest.raises(BagBoundaryError, match="index"):
        CampaignRecorder(root, "c")


def test_iter_campaigns_leaves_out_symlinks_out_of_the_root(
        root_and_outside: tuple[Path, Path]) -> None:
    root, outside = root_and_outside
    record(root, "inside", range(1))
    foreign = record(outside, "foreign", range(1))
    (root / "linked").symlink_to(foreign)
    assert [p.name for p in iter_campaigns(root)] == ["inside"]


def test_the_reports_refuse_a_campaign_symlinked_out_of_the_bag_root(
        root_and_outside: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    from grasp_density import grasp_drop_report
    from regrasp_cell.regrasp import report_cli

    root, outside = root_and_outside
    record(outside, "away", range(2))
    (root / "away").symlink_to(outside / "away", target_is_directory=True)
    for main in (report_cli.main, grasp_drop_report.main):
        assert main(["away", "--bag-root", str(root)]) == 2
        assert "outside" in capsys.readouterr().err
