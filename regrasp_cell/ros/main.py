"""The standard `main()` of a node: init, spin, clean shutdown on Ctrl-C or SIGTERM.

rclpy's own signal handling raises KeyboardInterrupt wherever the main thread happens to be,
which can cut a callback in half (say, between closing a bag and indexing it). Here SIGINT and
SIGTERM only set a flag; the executor finishes the callback it is in, then the nodes are
destroyed in order, so they can close their files.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from regrasp_cell.ros.executor import CellExecutor
from regrasp_cell.ros.services import error_text

POLL_S = 0.1
"""Longest time the executor waits before looking at the stop flag again (wall s)."""


def init(args: Sequence[str] | None = None) -> threading.Event:
    """rclpy.init without its signal handlers; returns the flag SIGINT and SIGTERM set."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return stop


def share_clock_subscription(nodes: Sequence[Node]) -> int:
    """Let the nodes of one process that run on sim time share one /clock subscription.

    rclpy gives every node with use_sim_time its own /clock subscription, so in a composed cell
    each published clock tick was taken and handled once per node (seven times in the regrasp
    cell, most of the cell's messages). Here the first such node's time source drives the
    clocks of the others, exactly as their own would (`set_ros_time_override` on each tick),
    and their subscriptions are destroyed. Returns how many subscriptions were removed.
    """
    # rclpy keeps a node's TimeSource private; its attach_clock/detach_node are public API
    on_sim_time = [n for n in nodes if n._time_source.ros_time_is_active]
    if len(on_sim_time) < 2:
        return 0
    shared = on_sim_time[0]._time_source
    for node in on_sim_time[1:]:
        node._time_source.detach_node()
        shared.attach_clock(node.get_clock())
    return len(on_sim_time) - 1


def single_threaded_open3d() -> bool:
    """Limit Open3D to one thread in this process if a node uses it (has imported it); True
    then.

    Open3D sums its reductions (the normal equations of ICP, the fitness and RMSE of
    evaluate_registration) in parallel with TBB, which combines the partial sums in whatever
    order its threads finish: the same cloud gave up to 19 bit-different poses in 40 estimates,
    and one with one thread, at the same cost (35 vs 33 ms an estimate). A grasp pose 1e-16 m
    off grew to millimetres of contact physics within a trial, so two runs of one campaign
    differed with the machine's load. Checked after the nodes are built, so that a process
    without Open3D does not pay its import.
    """
    open3d = sys.modules.get("open3d")
    if open3d is None:
        return False
    open3d.utility.set_max_threads(1)
    return True


def spin_nodes(nodes: Sequence[Node], stop: threading.Event) -> None:
    """Spin nodes on one executor until `stop` is set or a node ends the context, then destroy
    them (which closes their files) and shut rclpy down. Idle work (the simulator's physics
    tick) runs when no callback is ready (`CellExecutor`)."""
    share_clock_subscription(nodes)
    single_threaded_open3d()
    executor = CellExecutor()
    for node in nodes:
        executor.add_node(node)
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=POLL_S)
    except ExternalShutdownException:
        pass
    finally:
        for node in reversed(nodes):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        if rclpy.ok():
            rclpy.shutdown()


RCLError = rclpy_implementation.RCLError
"""What rclpy raises when rcl refuses a node's arguments (a malformed parameter file)."""


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Entry point body of a node executable; returns the process exit code."""
    try:
        stop = init(args)
        node = factory()
    except (ValueError, RCLError) as error:  # a bad parameter or parameter file: say which
        print(f"error: {error_text(error)}")
        if rclpy.ok():
            rclpy.shutdown()
        return 2
    spin_nodes([node], stop)
    return exit_code([node])


def exit_code(nodes: Sequence[Node]) -> int:
    """The process's exit code after its nodes ended: the largest `exit_code` a node set (a
    runner whose campaign could not start or was aborted sets 1), else 0."""
    return max((int(getattr(node, "exit_code", 0)) for node in nodes), default=0)


def request_shutdown(node: Node) -> None:
    """End the process's spin from inside a callback (a finished job ends its cell)."""
    node.context.try_shutdown()
