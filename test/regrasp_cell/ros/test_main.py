"""The nodes of one process on sim time share one /clock subscription (ros.main)."""

from __future__ import annotations

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock

from regrasp_cell.ros.conversions import stamp_from_ns
from regrasp_cell.ros.main import share_clock_subscription

pytestmark = pytest.mark.ros


def clock_subscriptions(nodes) -> int:
    return sum(1 for n in nodes for s in n.subscriptions if s.topic_name == "/clock")


def test_sim_time_nodes_share_one_clock_subscription_and_all_follow_it(ros) -> None:
    sim = [ros.add(Node(f"sim_{k}", context=ros.context,
                        parameter_overrides=[Parameter("use_sim_time", value=True)]))
           for k in range(3)]
    wall = ros.add(Node("wall", context=ros.context))
    assert clock_subscriptions([*sim, wall]) == 3
    assert share_clock_subscription([*sim, wall]) == 2
    assert clock_subscriptions([*sim, wall]) == 1
    publisher = ros.node("sim").create_publisher(Clock, "/clock", QoSProfile(depth=1))
    fired: list[int] = []
    for t_ns in (5_000_000_000, 7_000_000_000):
        publisher.publish(Clock(clock=stamp_from_ns(t_ns)))
        assert ros.spin_until(
            lambda t=t_ns: all(n.get_clock().now().nanoseconds == t for n in sim), 5)
        if not fired:
            # a sim-time timer of a node whose own subscription is gone runs on the shared clock
            sim[2].create_timer(0.5, lambda: fired.append(sim[2].get_clock().now().nanoseconds))
    assert ros.spin_until(lambda: bool(fired), 5)
    assert fired[0] == 7_000_000_000
    assert wall.get_clock().now().nanoseconds > 1_000_000_000_000_000_000  # still wall time
    assert share_clock_subscription([wall]) == 0


def test_a_process_with_open3d_runs_it_single_threaded_and_its_sums_repeat_exactly() -> None:
    import numpy as np
    import open3d as o3d

    from regrasp_cell.ros.main import single_threaded_open3d

    rng = np.random.default_rng(0)
    scene = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.normal(size=(20000, 3))))
    model = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.normal(size=(20000, 3))))
    move = np.eye(4)
    move[:3, 3] = [0.01, -0.02, 0.005]
    try:
        assert single_threaded_open3d()
        assert o3d.utility.get_max_threads() == 1
        results = {o3d.pipelines.registration.evaluate_registration(
            scene, model, 0.2, move).inlier_rmse for _ in range(20)}
    finally:
        o3d.utility.set_max_threads(0)  # the other tests of this process as before
    assert len(results) == 1  # with TBB's threads the last bits varied between repeats
