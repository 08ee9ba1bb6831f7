"""haptic_runner through ROS: a small protocol campaign (the bottle, grid and UBO, one run each,
a few probes and two lifts) on the simulated hand, camera, explorer and recorder; killed in the
middle of its second run and resumed; then the report from its bags.

Independent references: the simulator's ground truth, recorded beside every lift (a lift the
hand's sensors call held must have raised the object), and the explorer's determinism (the
redone run asks for the same first probes as the killed one).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.msg import HapticProbe, HapticRunResult

from haptic_explore.report_cli import main as report_main
from regrasp_cell.bagio import read_campaign, read_index
from regrasp_cell.nodes.bag_recorder import BagRecorder
from regrasp_cell.nodes.depth_camera import DepthCamera
from regrasp_cell.nodes.haptic_explorer import HapticExplorer
from regrasp_cell.nodes.haptic_runner import HapticRunner
from regrasp_cell.nodes.sim_world import SimWorldNode
from regrasp_cell.nodes.tactile_hand_driver import TactileHandDriver
from regrasp_cell.ros.qos import EVENT_QOS

pytestmark = pytest.mark.ros

SIM = [Parameter("use_sim_time", value=True)]
N_PROBES, N_LIFTS = 4, 2
TOPICS = ["/haptic/probes:regrasp_cell_interfaces/msg/HapticProbe",
          "/haptic/lifts:regrasp_cell_interfaces/msg/HapticLift",
          "/haptic/runs:regrasp_cell_interfaces/msg/HapticRunResult",
          "/tactile/state:regrasp_cell_interfaces/msg/TactileState"]


def _servers(ros, tmp_path: Path) -> list:
    """Explorer and recorder: the nodes a killed cell loses with the runner."""
    explorer = ros.add(HapticExplorer(context=ros.context, parameter_overrides=[
        *SIM, Parameter("run_store_dir", value=str(tmp_path / "runs")),
        Parameter("min_force_n", value=0.05)]))
    recorder = ros.add(BagRecorder(context=ros.context, parameter_overrides=[
        *SIM, Parameter("bag_root", value=str(tmp_path / "bags")),
        Parameter("topics", value=TOPICS), Parameter("close_delay_s", value=0.3),
        Parameter("discovery_period_s", value=0.1)]))
    return [explorer, recorder]


def _runner(ros) -> HapticRunner:
    return ros.add(HapticRunner(context=ros.context, parameter_overrides=[
        *SIM, Parameter("campaign", value="t"), Parameter("objects", value=["bottle"]),
        Parameter("methods", value=["grid", "ubo"]), Parameter("runs", value=1),
        Parameter("n_probes", value=N_PROBES), Parameter("n_lifts", value=N_LIFTS),
        Parameter("hold_s", value=2.0), Parameter("seed", value=4),
        Parameter("show_progress", value=False), Parameter("exit_when_done", value=False)]))


def _kill(ros, nodes: list) -> None:
    for node in nodes:
        ros.executor.remove_node(node)
        ros.nodes.remove(node)
        node.destroy_node()


@pytest.mark.timeout(300)
def test_protocol_campaign_records_probes_and_lifts_resumes_and_reports(ros, tmp_path):
    ros.add(SimWorldNode(context=ros.context, parameter_overrides=[
        *SIM, Parameter("scene", value="haptic_scene.yaml"), Parameter("steps_per_tick", value=24),
        Parameter("tactile_hand_pose", value=[0.30, 0.45, 0.35, 1.0, 0.0, 0.0, 0.0])]))
    ros.add(DepthCamera(context=ros.context, parameter_overrides=SIM))
    ros.add(TactileHandDriver(context=ros.context, parameter_overrides=SIM))
    helper = ros.node("helper")
    probes: list[HapticProbe] = []
    results: list[HapticRunResult] = []
    helper.create_subscription(HapticProbe, "/haptic/probes", probes.append, EVENT_QOS)
    helper.create_subscription(HapticRunResult, "/haptic/runs", results.append, EVENT_QOS)

    # first session: killed (runner, explorer, recorder) after two probes of the second run
    servers = _servers(ros, tmp_path)
    runner = _runner(ros)
    assert ros.spin_until(lambda: sum(p.trial_id == 1 for p in probes) >= 2, 150), (
        runner.campaign.machine.snapshot, runner.campaign.outcomes, [r.reason for r in results])
    assert len(results) == 1 and results[0].outcome == "completed", results
    killed = [list(p.x) for p in probes if p.trial_id == 1]
    _kill(ros, [runner, *servers])

    # second session: resumes at the second run, redone under a new explorer run id
    _servers(ros, tmp_path)
    runner = _runner(ros)
    assert ros.spin_until(lambda: runner.finished, 150), runner.campaign.machine.snapshot
    assert runner.campaign.outcomes == {"completed": 1}, runner.campaign.outcomes
    assert ros.spin_until(lambda: len(results) == 2, 10)
    assert [r.trial_id for r in results] == [0, 1]

    folder = tmp_path / "bags" / "t"
    assert ros.spin_until(lambda: len(read_index(folder)[0]) == 2, 10)  # the last bag closed
    read = read_campaign(folder, topics=[t.split(":")[0] for t in TOPICS])
    assert read.skipped == []
    assert [t.trial_id for t in read.trials] == [0, 1]
    assert len(list((tmp_path / "bags" / "t" / "_incomplete").iterdir())) == 1
    for trial, method in zip(read.trials, ["grid", "ubo"], strict=True):
        run = trial.first("/haptic/runs")
        assert (run.method, run.object, run.outcome) == (method, "bottle", "completed")
        ps = [m.msg for m in trial.messages["/haptic/probes"]]
        lifts = [m.msg for m in trial.messages["/haptic/lifts"]]
        assert [p.probe for p in ps] == list(range(N_PROBES))
        assert len({p.run_id for p in ps}) == 1
        lo0, hi0, lo1, hi1 = run.probe_bounds
        for p in ps:
            assert lo0 <= p.x[0] <= hi0 and lo1 <= p.x[1] <= hi1
            assert p.q_v >= 0 and (p.q_v == 0) == (p.n_contacts < 3 or "plane" in p.reason)
            assert len(p.tactile.fingers) == 4
        # the recommended grasp is one of the probes (grid: the best observation)
        assert any(np.allclose(run.best_x, p.x) for p in ps)
        if method == "grid":
            assert run.best_observed == pytest.approx(max(p.q_v for p in ps))
        # the detected bottle: 58 x 95 mm footprint (grip axis, length), 19 cm tall
        assert run.box_extent[0] == pytest.approx(0.058, abs=0.012)
        assert run.box_extent[1] == pytest.approx(0.095, abs=0.012)
        assert run.box_extent[2] == pytest.approx(0.19, abs=0.01)
        assert [lift.lift for lift in lifts] == list(range(N_LIFTS))
        assert run.stable + run.partial + run.failure == N_LIFTS
        expected = 100 * (10 * run.stable + 5 * run.partial) / (10 * N_LIFTS)
        assert run.stability_score == pytest.approx(expected)
        for lift in lifts:
            # decided from the fingertips; the ground truth recorded beside it agrees
            held = lift.outcome_name in ("stable", "partial")
            assert (lift.object_rise_true_m > 0.05) == held, lift
            assert len(lift.hand_offset) == 2 and len(lift.object_offset) == 3
    redone = read.trials[1].first("/haptic/probes")
    assert redone.run_id.endswith("-1")
    redo = [list(m.msg.x) for m in read.trials[1].messages["/haptic/probes"]]
    # the same seeded explorer: the same probes, up to the GP's response to metrics that the
    # fresh simulator process reproduces only to about 1e-6 (seen: 1.4e-7 m apart)
    np.testing.assert_allclose(redo[: len(killed)], killed, rtol=0, atol=1e-4)
    assert any(p.q_v > 0 for p in probes), "no probe touched the bottle with 3 fingers"

    out = tmp_path / "report"
    assert report_main(["t", "--bag-root", str(tmp_path / "bags"), "--out", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "2 runs (2 completed), 8 probes, 4 lifts." in text
    assert "| Exp 1 |" in text and (out / "fig5_convergence_stability.png").exists()
    # campaigns are pooled as shards of one protocol: one that repeats runs, or is missing,
    # is refused (the pooling itself: test/haptic_explore/protocol/test_report.py)
    shutil.copytree(folder, tmp_path / "bags" / "t_copy")
    assert report_main(["t", "t_copy", "--bag-root", str(tmp_path / "bags")]) == 2
    assert report_main(["t", "missing", "--bag-root", str(tmp_path / "bags")]) == 2

