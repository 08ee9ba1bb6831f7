"""Shared fixtures. ROS tests get their own DDS domain, localhost-only discovery, one context
per test and a harness that spins nodes on one executor with deadlines instead of sleeps."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

from regrasp_cell.ros.domains import lease_domain  # noqa: E402 (no rclpy import)

# Set before rclpy is first imported (its import re-executes the interpreter with this environment,
# which gives up the lease; the re-executed process leases the same domain again). Each test
# session leases its own domain, one no other process on the host holds (an explicit
# ROS_DOMAIN_ID is the one tried first).
_SESSION_LEASE = lease_domain(int(os.environ.get("ROS_DOMAIN_ID", 1 + os.getpid() % 100)))
os.environ.update(_SESSION_LEASE.environment())  # a `cell` a test starts leases nothing
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")

# The ROS wheels re-execute the interpreter on the first `import rclpy`; do it here, while pytest
# has only just started, rather than halfway through the run.
import rclpy  # noqa: E402

_FIRST_DOMAIN = int(os.environ["ROS_DOMAIN_ID"])
_harnesses = 0


class RosHarness:
    """Nodes of one test on one executor (the cells' CellExecutor), spun until a condition
    holds or a deadline passes.

    Each harness leases its own DDS domain, the next free one after the last harness's (and sets
    ROS_DOMAIN_ID for the processes the test starts): participants of earlier tests, destroyed
    but still in peers' discovery caches, then cannot confuse this test's discovery, and no
    other test run on the host shares it.
    """

    def __init__(self) -> None:
        from regrasp_cell.ros.executor import CellExecutor

        global _harnesses
        _harnesses += 1
        self.lease = lease_domain(_FIRST_DOMAIN + _harnesses)
        self.domain_id = self.lease.domain_id
        os.environ.update(self.lease.environment())
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.executor = CellExecutor(context=self.context)
        self.nodes: list = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name: str):
        """A plain helper node in this test's context."""
        from rclpy.node import Node

        return self.add(Node(name, context=self.context))

    def spin_until(self, condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
        """Spin until `condition()` is true; False when `timeout_s` wall seconds pass first."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def run(self, coroutine, timeout_s: float = 10.0):
        """Run `coroutine` as a task of this executor until it ends (within `timeout_s` wall
        seconds); its result, or the exception it raised, for the test to inspect."""
        async def captured():
            try:
                return await coroutine
            except Exception as error:  # the test inspects it
                return error

        task = self.executor.create_task(captured())
        assert self.spin_until(task.done, timeout_s), "the task did not end"
        return task.result()

    def call(self, client, request, timeout_s: float = 10.0):
        """Wait for the service, call it, spin until the answer arrives."""
        assert self.spin_until(client.service_is_ready, timeout_s), f"{client.srv_name} not ready"
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout_s), f"{client.srv_name} did not answer"
        return future.result()

    def close(self) -> None:
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        self.context.try_shutdown()
        self.lease.release()
        os.environ.update(_SESSION_LEASE.environment())


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    harness = RosHarness()
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture
def venv_bin() -> Path:
    import sys

    return Path(sys.executable).parent
