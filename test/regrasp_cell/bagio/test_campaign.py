"""Campaign folders: per-trial bags, the index, and recovery after crashes and kills."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from regrasp_cell.bagio import BagWriteError, CampaignRecorder, TopicSpec, read_campaign
from regrasp_cell.bagio.campaign import INDEX_FILE, validate_campaign_name
from regrasp_cell.bagio.typestore import cell_typestore

STRING = TopicSpec("/note", "std_msgs/msg/String")


def cdr(text: str) -> bytes:
    store = cell_typestore()
    return bytes(store.serialize_cdr(store.types["std_msgs/msg/String"](data=text), STRING.msgtype))


def record_trials(recorder: CampaignRecorder, trial_ids: range, per_trial: int = 3) -> None:
    for trial in trial_ids:
        recorder.begin_trial(trial, start_ns=trial * 100, seed=1000 + trial)
        for k in range(per_trial):
            recorder.write(trial, STRING, trial * 100 + k, cdr(f"{trial}:{k}"))
        recorder.end_trial(trial, "grasped" if trial % 2 else "lost", end_ns=trial * 100 + 99)


def test_trials_are_indexed_and_read_back(tmp_path: Path) -> None:
    recorder = CampaignRecorder(tmp_path, "c")
    record_trials(recorder, range(4))
    assert recorder.next_trial_id == 4
    read = read_campaign(tmp_path / "c")
    assert [t.trial_id for t in read.trials] == [0, 1, 2, 3]
    assert [t.outcome for t in read.trials] == ["lost", "grasped", "lost", "grasped"]
    assert [t.seed for t in read.trials] == [1000, 1001, 1002, 1003]
    assert [m.msg.data for m in read.trials[2].messages["/note"]] == ["2:0", "2:1", "2:2"]
    assert read.skipped == []


def test_a_recorded_trial_id_is_refused(tmp_path: Path) -> None:
    recorder = CampaignRecorder(tmp_path, "c")
    record_trials(recorder, range(2))
    with pytest.raises(BagWriteError, match="already recorded"):
        recorder.begin_trial(1, 0)
    reopened = CampaignRecorder(tmp_path, "c")
    with pytest.raises(BagWriteError, match="already recorded"):
        reopened.begin_trial(0, 0)


def test_write_outside_an_open_trial_is_refused(tmp_path: Path) -> None:
    recorder = CampaignRecorder(tmp_path, "c")
    with pytest.raises(BagWriteError, match="not open"):
        recorder.write(0, STRING, 1, cdr("x"))


def test_unfinished_trial_is_moved_aside_on_restart(tmp_path: Path) -> None:
    recorder = CampaignRecorder(tmp_path, "c")
    record_trials(recorder, range(3))
    recorder.begin_trial(3, 300)
    recorder.write(3, STRING, 301, cdr("in flight"))
    # a crash: the recorder object is dropped without closing the trial
    reopened = CampaignRecorder(tmp_path, "c")
    assert sorted(reopened.index) == [0, 1, 2]
    assert reopened.next_trial_id == 3
    assert any("unfinished" in note for note in reopened.notes)
    assert not (tmp_path / "c" / "trial_000003").exists()
    assert (tmp_path / "c" / "_incomplete" / "trial_000003.0").is_dir()
    record_trials(reopened, range(3, 5))
    assert [t.trial_id for t in read_campaign(tmp_path / "c").trials] == [0, 1, 2, 3, 4]


def test_finished_bag_missing_from_index_is_indexed_on_restart(tmp_path: Path) -> None:
    recorder = CampaignRecorder(tmp_path, "c")
    record_trials(recorder, range(3))
    index = tmp_path / "c" / INDEX_FILE
    lines = index.read_text().splitlines()
    index.write_text("\n".join(lines[:2]) + "\n")  # crash between closing bag 2 and indexing it
    reopened = CampaignRecorder(tmp_path, "c")
    assert sorted(reopened.index) == [0, 1, 2]
    assert reopened.index[2].seed == 1002 and reopened.index[2].outcome == "lost"
    assert reopened.index[2].message_count == 3


def test_torn_index_line_is_skipped_with_a_note(tmp_path: Path) -> None:
    recorder = CampaignRecorder(tmp_path, "c")
    record_trials(recorder, range(2))
    with (tmp_path / "c" / INDEX_FILE).open("a") as handle:
        handle.write('{"trial_id": 2, "bag": "tri')
    read = read_campaign(tmp_path / "c")
    assert [t.trial_id for t in read.trials] == [0, 1]
    assert any("unreadable index line" in note for note in read.skipped)


def test_corrupt_trial_bag_is_skipped_and_reported(tmp_path: Path) -> None:
    recorder = CampaignRecorder(tmp_path, "c")
    record_trials(recorder, range(3))
    (mcap,) = (tmp_path / "c" / "trial_000001").glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[:40])
    seen: list[str] = []
    read = read_campaign(tmp_path / "c", on_skip=seen.append)
    assert [t.trial_id for t in read.trials] == [0, 2]
    assert len(read.skipped) == 1 and "trial_000001" in read.skipped[0]
    assert seen == read.skipped


@pytest.mark.parametrize("name", ["../up", "a/b", "", ".hidden", "x" * 200])
def test_campaign_names_are_plain_folder_names(name: str) -> None:
    with pytest.raises(ValueError, match="campaign"):
        validate_campaign_name(name)


WRITER_SCRIPT = textwrap.dedent(
    """
    import sys, time
    from regrasp_cell.bagio import CampaignRecorder, TopicSpec
    from regrasp_cell.bagio.typestore import cell_typestore
    store = cell_typestore()
    spec = TopicSpec("/note", "std_msgs/msg/String")
    recorder = CampaignRecorder(sys.argv[1], "killed")
    trial = recorder.next_trial_id
    while True:
        recorder.begin_trial(trial, trial)
        for k in range(20):
            msg = store.types["std_msgs/msg/String"](data="x" * 2000)
            recorder.write(trial, spec, trial * 100 + k, store.serialize_cdr(msg, spec.msgtype))
        recorder.end_trial(trial, "grasped", trial * 100 + 99)
        print(trial, flush=True)
        trial += 1
    """
)


def test_sigkill_mid_write_loses_at_most_the_trial_in_flight(tmp_path: Path) -> None:
    """Kill a writing process three times; every indexed trial stays readable, none repeats."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    finished_before_kill = []
    for _ in range(3):
        child = subprocess.Popen(
            [sys.executable, "-c", WRITER_SCRIPT, str(tmp_path)],
            stdout=subprocess.PIPE, text=True, env=env,
        )
        last = None
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # wait for a few finished trials, then kill
            line = child.stdout.readline()
            if line.strip():
                last = int(line)
                if len(finished_before_kill) == 0 or last >= finished_before_kill[-1] + 3:
                    break
        child.send_signal(signal.SIGKILL)
        child.wait()
        assert last is not None, "writer made no progress"
        finished_before_kill.append(last)
    recorder = CampaignRecorder(tmp_path, "killed")
    read = read_campaign(tmp_path / "killed")
    ids = [t.trial_id for t in read.trials]
    assert read.skipped == []
    assert ids == sorted(set(ids)), "a trial was recorded twice"
    assert ids == list(range(len(ids))), "a finished trial was lost"
    assert ids[-1] >= finished_before_kill[-1]
    assert all(len(t.messages["/note"]) == 20 for t in read.trials)
    index_lines = (tmp_path / "killed" / INDEX_FILE).read_text().splitlines()
    assert sorted(json.loads(x)["trial_id"] for x in index_lines) == ids
    assert recorder.next_trial_id == len(ids)
