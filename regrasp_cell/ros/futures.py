"""Awaiting rclpy futures with a deadline inside `async def` callbacks.

A client (or action client) awaited inside a callback must be in a callback group other than the
awaiting callback's: a node's default group is mutually exclusive, so the answer could never be
handled while the callback waits (a deadlock). Create such clients with
`callback_group=ReentrantCallbackGroup()`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Generator
from typing import Any, TypeVar

from rclpy.guard_condition import GuardCondition
from rclpy.node import Node
from rclpy.task import Future

ResultT = TypeVar("ResultT")


class _NextSpin:
    """Awaiting this yields once: the executor resumes the task on its next iteration."""

    def __await__(self) -> Generator[None, None, None]:
        yield


async def wait_for(node: Node, future: Future, timeout_s: float, *, steady: bool = False) -> Any:
    """The future's result, or None when `timeout_s` passes first.

    The deadline is in the node's clock (simulated seconds under use_sim_time) unless `steady`
    (wall seconds). The executor keeps running other callbacks while this waits.
    """
    if steady:
        deadline = time.monotonic() + timeout_s

        def expired() -> bool:
            return time.monotonic() > deadline
    else:
        clock = node.get_clock()
        deadline_ns = clock.now().nanoseconds + int(timeout_s * 1e9)

        def expired() -> bool:
            return clock.now().nanoseconds > deadline_ns

    while not future.done():
        if expired():
            return None
        await _NextSpin()
    return future.result()


async def wait_until(condition: Callable[[], bool]) -> None:
    """Yield to the executor until `condition()` holds (e.g. a worker thread finished)."""
    while not condition():
        await _NextSpin()


async def in_worker(work: Callable[[], ResultT], wake: GuardCondition) -> ResultT:
    """work()'s result, or what it raised, computed in a worker thread while the awaiting
    callback yields to the executor, which goes on answering other requests. `wake`, a guard
    condition of the node, is triggered when the work ends, so that the executor's wait returns
    at once and resumes the callback."""
    done = threading.Event()
    outcome: dict[str, Any] = {}

    def run() -> None:
        try:
            outcome["result"] = work()
        except Exception as error:  # handed to the awaiting callback
            outcome["error"] = error
        finally:
            done.set()
            wake.trigger()

    threading.Thread(target=run, daemon=True).start()
    await wait_until(done.is_set)
    if "error" in outcome:
        raise outcome["error"]
    return outcome["result"]
