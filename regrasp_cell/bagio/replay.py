"""The recorded-time cursor of a replay, as `ros2 bag play --clock` keeps it: which messages are
due at a wall time and what /clock says then, with a rate, a start offset, pause and loop.

Times are int nanoseconds: bag times are the recorded log times, wall times the caller's
monotonic seconds. No rclpy here: the bag_replay node feeds it the steady clock.
"""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Sequence

NS_PER_S = 1_000_000_000


class ReplayCursor:
    """Messages (by index into sorted log times) due for publishing, and the bag time.

    At `rate` > 0 the bag time runs at `rate` times the wall time from `start_offset_ns` after
    the first message; at rate 0 it jumps to each batch's last message (no waiting). A pause
    freezes the bag time; a resume goes on from it. With `loop` the replay starts again at the
    offset once the last message is out (the bag time jumps back, as rosbag2's does).
    """

    def __init__(self, times_ns: Sequence[int], *, rate: float, start_offset_ns: int = 0,
                 loop: bool = False, paused: bool = False) -> None:
        if rate < 0:
            raise ValueError(f"rate must be >= 0, got {rate}")
        if start_offset_ns < 0:
            raise ValueError(f"start_offset_ns must be >= 0, got {start_offset_ns}")
        if any(b < a for a, b in itertools.pairwise(times_ns)):
            raise ValueError("times_ns must be sorted")
        self.times_ns = list(times_ns)
        self.rate = rate
        self.loop = loop
        self.paused = paused
        self.loops = 0
        first = self.times_ns[0] if self.times_ns else 0
        self.start_ns = first + start_offset_ns
        self.end_ns = self.times_ns[-1] if self.times_ns else first
        self._first_index = bisect.bisect_left(self.times_ns, self.start_ns)
        self.next_index = self._first_index
        self._anchor_wall_s: float | None = None
        self._anchor_bag_ns = self.start_ns

    @property
    def started(self) -> bool:
        return self._anchor_wall_s is not None

    @property
    def done(self) -> bool:
        """Every message from the offset on is out and the replay does not loop."""
        return self.next_index >= len(self.times_ns) and not (self.loop and self._has_messages)

    @property
    def _has_messages(self) -> bool:
        return self._first_index < len(self.times_ns)

    def start(self, now_s: float) -> None:
        """Begin the replay at wall time `now_s` (the bag time stands still while paused)."""
        self._anchor_wall_s = now_s

    def pause(self, now_s: float) -> None:
        if self.started and not self.paused:
            self._anchor_bag_ns = self.bag_time_ns(now_s)
            self._anchor_wall_s = now_s
        self.paused = True

    def resume(self, now_s: float) -> None:
        if self.paused and self.started:
            self._anchor_wall_s = now_s
        self.paused = False

    def bag_time_ns(self, now_s: float) -> int:
        """The recorded time the replay is at: what /clock publishes at wall time `now_s`."""
        if self._anchor_wall_s is None or self.paused or self.rate == 0:
            return self._anchor_bag_ns
        elapsed_ns = round((now_s - self._anchor_wall_s) * NS_PER_S * self.rate)
        return min(self.end_ns, self._anchor_bag_ns + max(0, elapsed_ns))

    def due(self, now_s: float, batch_size: int) -> range:
        """The indices of the messages to publish at wall time `now_s` (then taken as sent);
        at rate 0 at most `batch_size` of them."""
        if not self.started or self.paused:
            return range(0)
        if self.next_index >= len(self.times_ns):
            if self.loop and self._has_messages:
                self.loops += 1
                self.next_index = self._first_index
                self._anchor_bag_ns = self.start_ns
                self._anchor_wall_s = now_s
            return range(0)
        begin = self.next_index
        if self.rate == 0:
            end = min(len(self.times_ns), begin + batch_size)
            self._anchor_bag_ns = self.times_ns[end - 1]
        else:
            end = bisect.bisect_right(self.times_ns, self.bag_time_ns(now_s), lo=begin)
        self.next_index = end
        return range(begin, end)
