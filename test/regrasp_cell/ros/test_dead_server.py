"""A server whose process is SIGKILLed mid-call is a Fault within seconds, through the cell's
DDS profile (config/fastdds.xml: a 2 s participant lease) and the ports' vanished-server check:
a pose estimate waits for a killed estimator's answer no longer than the lease plus
`clock_stall_s`."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
from rclpy.clock import Clock, ClockType

from regrasp_cell.campaign import EstimateQuery, Fault
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.ports import RosPoseEstimator
from regrasp_cell.ros.steps import RunnerSteps

REPO = Path(__file__).resolve().parents[3]
PROFILE = REPO / "config" / "fastdds.xml"
LEASE_S = 2.0  # the profile's
STALL_S = 0.5  # the probe's clock_stall_s
SLACK_S = 2.0  # a loaded machine: the last announcement before the kill, check periods

SILENT_SERVER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import rclpy
    from regrasp_cell_interfaces.srv import EstimatePose
    rclpy.init()
    node = rclpy.create_node("silent_estimator")
    def never_answer(request, response):
        Path(sys.argv[1]).touch()  # the call arrived
        time.sleep(600)
        return response
    node.create_service(EstimatePose, "/pose_estimator/estimate", never_answer)
    rclpy.spin(node)
""")


class Probe(RunnerSteps, CellNode):
    """The runner side: its bounded waits and the estimator port, nothing else."""

    clock_stall_s = STALL_S

    def __init__(self, **kwargs: object) -> None:
        super().__init__("dead_server_probe", **kwargs)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)


def test_a_killed_estimator_is_a_fault_within_its_lease_and_the_stall_time(ros, tmp_path) -> None:
    asked = tmp_path / "asked"
    env = {**os.environ, "PYTHONPATH": str(REPO), "FASTRTPS_DEFAULT_PROFILES_FILE": str(PROFILE)}
    server = subprocess.Popen([sys.executable, "-c", SILENT_SERVER, str(asked)], env=env,
                              start_new_session=True)
    try:
        probe = ros.add(Probe(context=ros.context))
        port = RosPoseEstimator(probe, timeout_s=60.0)
        query = EstimateQuery(object="cube", roi_min=np.zeros(3), roi_max=np.ones(3))
        async def estimate() -> object:
            try:
                return await port.estimate(query, "estimate the cube")
            except Fault as fault:  # the test inspects it
                return fault

        task = ros.executor.create_task(estimate())
        assert ros.spin_until(asked.exists, 30.0), "the estimator never got the call"
        os.killpg(server.pid, signal.SIGKILL)
        killed = time.monotonic()
        assert ros.spin_until(task.done, 20.0)
        reaction_s = time.monotonic() - killed
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGKILL)
        server.wait()
    error = task.result()
    assert isinstance(error, Fault)
    assert str(error).startswith("estimate the cube: its server is gone (for ")
    assert STALL_S < reaction_s < LEASE_S + STALL_S + SLACK_S  # 20 s lease without the profile
