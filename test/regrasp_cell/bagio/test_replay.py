"""The replay cursor: bag time and due messages under rate, start offset, pause and loop."""

from __future__ import annotations

import pytest

from regrasp_cell.bagio.replay import NS_PER_S, ReplayCursor

T0_NS = 5 * NS_PER_S
TIMES_NS = [T0_NS + k * NS_PER_S // 10 for k in range(11)]  # 5.0 s .. 6.0 s every 0.1 s
BATCH = 100


def test_bag_time_runs_at_rate_times_wall_time_and_stops_at_the_last_message() -> None:
    cursor = ReplayCursor(TIMES_NS, rate=2.0)
    assert cursor.due(100.0, BATCH) == range(0)  # not started
    cursor.start(100.0)
    assert cursor.bag_time_ns(100.0) == T0_NS
    assert cursor.due(100.0, BATCH) == range(0, 1)
    assert cursor.bag_time_ns(100.2) == T0_NS + 4 * NS_PER_S // 10
    assert cursor.due(100.2, BATCH) == range(1, 5)
    assert cursor.due(100.2, BATCH) == range(0)
    assert cursor.bag_time_ns(200.0) == TIMES_NS[-1]
    assert cursor.due(200.0, BATCH) == range(5, 11)
    assert cursor.done


def test_pause_freezes_the_bag_time_and_resume_goes_on_from_it() -> None:
    cursor = ReplayCursor(TIMES_NS, rate=1.0)
    cursor.start(0.0)
    cursor.due(0.25, BATCH)
    cursor.pause(0.25)
    assert cursor.bag_time_ns(10.0) == T0_NS + NS_PER_S // 4
    assert cursor.due(10.0, BATCH) == range(0)
    cursor.resume(10.0)
    assert cursor.bag_time_ns(10.1) == T0_NS + 35 * NS_PER_S // 100
    assert cursor.due(10.1, BATCH) == range(3, 4)


def test_start_paused_publishes_nothing_until_resumed() -> None:
    cursor = ReplayCursor(TIMES_NS, rate=1.0, paused=True)
    cursor.start(0.0)
    assert cursor.due(5.0, BATCH) == range(0)
    assert cursor.bag_time_ns(5.0) == T0_NS
    cursor.resume(5.0)
    assert cursor.due(5.0, BATCH) == range(0, 1)


def test_start_offset_skips_earlier_messages_and_starts_the_clock_there() -> None:
    cursor = ReplayCursor(TIMES_NS, rate=1.0, start_offset_ns=NS_PER_S // 2)
    cursor.start(0.0)
    assert cursor.bag_time_ns(0.0) == T0_NS + NS_PER_S // 2
    assert cursor.due(0.0, BATCH) == range(5, 6)


def test_loop_starts_again_at_the_offset() -> None:
    cursor = ReplayCursor(TIMES_NS, rate=1.0, start_offset_ns=NS_PER_S // 2, loop=True)
    cursor.start(0.0)
    assert cursor.due(1.0, BATCH) == range(5, 11)
    assert not cursor.done
    assert cursor.due(1.0, BATCH) == range(0)  # wraps
    assert (cursor.loops, cursor.bag_time_ns(1.0)) == (1, T0_NS + NS_PER_S // 2)
    assert cursor.due(1.15, BATCH) == range(5, 7)


def test_rate_zero_sends_batches_and_the_clock_jumps_to_each_batch_end() -> None:
    cursor = ReplayCursor(TIMES_NS, rate=0.0)
    cursor.start(0.0)
    assert cursor.due(0.0, 4) == range(0, 4)
    assert cursor.bag_time_ns(0.0) == TIMES_NS[3]
    assert cursor.due(0.0, 4) == range(4, 8)
    assert cursor.due(0.0, 4) == range(8, 11)
    assert cursor.done and cursor.bag_time_ns(0.0) == TIMES_NS[-1]


def test_an_empty_bag_is_done_at_once_even_looping() -> None:
    assert ReplayCursor([], rate=1.0, loop=True).done


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"rate": -1.0}, "rate"), ({"rate": 1.0, "start_offset_ns": -1}, "start_offset_ns")])
def test_bad_settings_are_refused_by_name(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        ReplayCursor(TIMES_NS, **kwargs)


def test_unsorted_times_are_refused() -> None:
    with pytest.raises(ValueError, match="sorted"):
        ReplayCursor([2, 1], rate=1.0)
