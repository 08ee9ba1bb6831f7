"""Messages reach their trial even when topics are delivered out of order around trial events."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from regrasp_cell.bagio import BagWriter, CampaignRecorder, TopicSpec, read_campaign
from regrasp_cell.bagio import campaign as campaign_module
from regrasp_cell.bagio.errors import BagStorageError
from regrasp_cell.bagio.trial_router import TrialRouter
from regrasp_cell.bagio.typestore import cell_typestore

NOTE = TopicSpec("/note", "std_msgs/msg/String")


def cdr(text: str) -> bytes:
    store = cell_typestore()
    return bytes(store.serialize_cdr(store.types["std_msgs/msg/String"](data=text), NOTE.msgtype))


def notes(tmp_path: Path) -> dict[int, list[str]]:
    read = read_campaign(tmp_path / "c")
    return {t.trial_id: [m.msg.data for m in t.messages.get("/note", [])] for t in read.trials}


def test_in_order_messages_land_in_their_trials(tmp_path: Path) -> None:
    router = TrialRouter(tmp_path)
    for trial in range(3):
        router.start("c", trial, trial * 100, seed=trial)
        router.write(NOTE, trial * 100 + 10, cdr(f"t{trial}"))
        router.end("c", trial, "grasped", trial * 100 + 50, now_s=0.0)
    router.close()
    assert notes(tmp_path) == {0: ["t0"], 1: ["t1"], 2: ["t2"]}


def test_message_handled_before_its_trials_start_event_is_kept(tmp_path: Path) -> None:
    router = TrialRouter(tmp_path)
    router.write(NOTE, 105, cdr("early-but-in-trial-1"))
    router.write(NOTE, 90, cdr("between-trials"))
    router.start("c", 1, 100, seed=0)
    router.end("c", 1, "lost", 150, now_s=0.0)
    router.close()
    assert notes(tmp_path) == {1: ["early-but-in-trial-1"]}
    assert router.dropped == 1


def test_message_handled_after_its_trials_end_event_is_kept(tmp_path: Path) -> None:
    router = TrialRouter(tmp_path)
    router.start("c", 0, 0, seed=0)
    router.end("c", 0, "grasped", 50, now_s=0.0)
    router.write(NOTE, 120, cdr("early-trial-1"))
    router.start("c", 1, 100, seed=0)
    router.write(NOTE, 40, cdr("late-trial-0, after trial 1 started"))
    router.write(NOTE, 130, cdr("trial-1"))
    router.end("c", 1, "grasped", 150, now_s=0.0)
    router.close()
    assert notes(tmp_path) == {
        0: ["late-trial-0, after trial 1 started"],
        1: ["early-trial-1", "trial-1"],
    }


def test_ended_trials_close_after_the_delay(tmp_path: Path) -> None:
    router = TrialRouter(tmp_path)
    router.start("c", 0, 0, seed=0)
    router.end("c", 0, "grasped", 50, now_s=10.0)
    assert router.flush(now_s=10.3, delay_s=0.5) == []
    assert [r.trial_id for r in router.flush(now_s=10.6, delay_s=0.5)] == [0]
    assert router.campaign("c").index[0].outcome == "grasped"


def test_end_of_a_trial_that_is_not_open_is_refused(tmp_path: Path) -> None:
    router = TrialRouter(tmp_path)
    router.start("c", 0, 0, seed=0)
    assert router.end("c", 5, "grasped", 10, now_s=0.0) is False
    assert router.end("other", 0, "grasped", 10, now_s=0.0) is False
    assert router.end("c", 0, "grasped", 10, now_s=0.0) is True


def test_start_without_end_moves_the_unfinished_trial_aside(tmp_path: Path) -> None:
    router = TrialRouter(tmp_path)
    router.start("c", 0, 0, seed=0)
    router.write(NOTE, 5, cdr("orphan"))
    router.start("c", 1, 100, seed=0)
    router.end("c", 1, "grasped", 150, now_s=0.0)
    router.close()
    assert notes(tmp_path) == {1: []}
    assert (tmp_path / "c" / "_incomplete" / "trial_000000.0").is_dir()


def test_buffer_between_trials_is_bounded(tmp_path: Path) -> None:
    router = TrialRouter(tmp_path, max_buffered=4)
    for k in range(10):
        router.write(NOTE, 200 + k, cdr(str(k)))
    router.start("c", 0, 0, seed=0)
    router.end("c", 0, "grasped", 1000, now_s=0.0)
    router.close()
    assert notes(tmp_path) == {0: ["6", "7", "8", "9"]}
    assert router.dropped == 6


def test_next_trials_message_handled_before_this_trials_end_event(tmp_path: Path) -> None:
    """Events lag behind data: trial 1's message arrives while trial 0 still looks open."""
    router = TrialRouter(tmp_path)
    router.start("c", 0, 0, seed=0)
    router.write(NOTE, 10, cdr("trial-0"))
    router.write(NOTE, 110, cdr("trial-1, before trial 0's end was handled"))
    router.end("c", 0, "grasped", 50, now_s=0.0)
    router.start("c", 1, 100, seed=0)
    router.end("c", 1, "lost", 150, now_s=0.0)
    router.close()
    assert notes(tmp_path) == {0: ["trial-0"], 1: ["trial-1, before trial 0's end was handled"]}


def _refuse(errno_code: int, path: str):
    def refused(*_args: object, **_kwargs: object) -> None:
        raise OSError(errno_code, os.strerror(errno_code), path)
    return refused


@pytest.mark.parametrize("where", ["open", "write", "index"])
def test_storage_that_refuses_a_write_stops_the_campaign_and_keeps_it_resumable(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, where: str) -> None:
    """Tests run as root here, which chmod does not stop: the storage's refusal is an OSError
    raised where the recorder opens a bag, writes a message or appends the index."""
    router = TrialRouter(tmp_path)
    router.start("c", 0, 0, seed=0)
    router.write(NOTE, 10, cdr("t0"))
    router.end("c", 0, "grasped", 50, now_s=0.0)
    router.flush()
    bad = str(tmp_path / "c" / "trial_000001")
    code = {"open": errno.EROFS, "write": errno.ENOSPC, "index": errno.EPERM}[where]
    with monkeypatch.context() as patch:
        if where == "open":
            patch.setattr(campaign_module, "BagWriter", _refuse(code, bad))
        elif where == "write":
            patch.setattr(BagWriter, "write", _refuse(code, bad))
        else:
            patch.setattr(CampaignRecorder, "_append_index", _refuse(code, bad))
        with pytest.raises(BagStorageError) as raised:
            router.start("c", 1, 100, seed=1)
            router.write(NOTE, 110, cdr("t1"))
            router.end("c", 1, "grasped", 150, now_s=0.0)
            router.flush()
        assert str(raised.value) == f"cannot write {bad}: {os.strerror(code)}"
        assert raised.value.campaign == "c" and router.failed["c"] is raised.value
        assert router.pending("c") == [] and router.open_trial is None
        with pytest.raises(BagStorageError):  # refused without touching the storage
            router.start("c", 1, 200, seed=1)
        router.close()
    assert notes(tmp_path) == {0: ["t0"]}
    # writable again: the campaign resumes where it stood; a bag finished but not indexed
    # is indexed, an unfinished one set aside
    router.retry("c")
    resumed = router.campaign("c")
    if where == "index":
        assert sorted(resumed.index) == [0, 1]
        assert notes(tmp_path) == {0: ["t0"], 1: ["t1"]}
        return
    assert sorted(resumed.index) == [0]
    router.start("c", 1, 300, seed=1)
    router.write(NOTE, 310, cdr("t1 again"))
    router.end("c", 1, "grasped", 350, now_s=0.0)
    router.close()
    assert notes(tmp_path) == {0: ["t0"], 1: ["t1 again"]}


def test_pending_lists_the_open_and_the_closing_trials_of_a_campaign(tmp_path: Path) -> None:
    router = TrialRouter(tmp_path)
    router.start("c", 0, 0, seed=0)
    assert router.pending("c") == [0] and router.pending("d") == []
    router.end("c", 0, "grasped", 50, now_s=1.0)
    router.start("c", 1, 100, seed=0)
    assert router.pending("c") == [0, 1]
    router.flush(now_s=2.0, delay_s=0.5)
    assert router.pending("c") == [1]
