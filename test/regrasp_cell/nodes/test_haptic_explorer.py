"""haptic_explorer through ROS: runs against the core explorers' direct answers, a server restart
on the same run store, the metric helper against haptic_explore.wrench_space, and refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import Point, Vector3
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.msg import TactileState
from regrasp_cell_interfaces.srv import (
    HapticAsk,
    HapticBest,
    HapticCreateRun,
    HapticListRuns,
    HapticMetric,
    HapticTell,
)

from haptic_explore.explorer import BayesOpt, UniformGrid, UnscentedBayesOpt
from haptic_explore.wrench_space import force_wrench_space_volume, grasp_wrench_space
from regrasp_cell.nodes.haptic_explorer import HapticExplorer

REPO = Path(__file__).resolve().parents[3]
BOUNDS = [0.30, 0.45, -0.04, 0.04]  # m: 15 cm along the object, +- 4 cm across (paper 003)
BOX = [[0.30, 0.45], [-0.04, 0.04]]
COV = [4e-5, 0.0, 0.0, 1e-5]  # m^2: 6.3 mm and 3.2 mm placement error


def q_v(x) -> float:
    """A smooth stand-in for the measured Q_v (N^3): a peak of 30 at (0.40, 0.01)."""
    x = np.asarray(x)
    return float(30.0 * np.exp(-((x[0] - 0.40) ** 2) / (2 * 0.03**2)
                               - ((x[1] - 0.01) ** 2) / (2 * 0.02**2)))


def server(ros, folder: Path | None, **overrides) -> HapticExplorer:
    params = [Parameter("run_store_dir", value="" if folder is None else str(folder))]
    params += [Parameter(k, value=v) for k, v in overrides.items()]
    return ros.add(HapticExplorer(context=ros.context, parameter_overrides=params))


def stop(ros, node: HapticExplorer) -> None:
    ros.executor.remove_node(node)
    ros.nodes.remove(node)
    node.destroy_node()


class Clients:
    def __init__(self, ros) -> None:
        self.ros = ros
        node = ros.node("trial_runner")
        self.create = node.create_client(HapticCreateRun, "/haptic_explorer/create_run")
        self.ask_c = node.create_client(HapticAsk, "/haptic_explorer/ask")
        self.tell_c = node.create_client(HapticTell, "/haptic_explorer/tell")
        self.best_c = node.create_client(HapticBest, "/haptic_explorer/best")
        self.list_c = node.create_client(HapticListRuns, "/haptic_explorer/list_runs")
        self.metric_c = node.create_client(HapticMetric, "/haptic_explorer/metric")

    def new_run(self, **fields) -> HapticCreateRun.Response:
        fields.setdefault("bounds", BOUNDS)
        return self.ros.call(self.create, HapticCreateRun.Request(**fields))

    def ask(self, run_id: str) -> HapticAsk.Response:
        return self.ros.call(self.ask_c, HapticAsk.Request(run_id=run_id))

    def tell(self, run_id: str, x, metric: float) -> HapticTell.Response:
        return self.ros.call(self.tell_c, HapticTell.Request(run_id=run_id, x=list(x),
                                                             metric=metric))

    def best(self, run_id: str) -> HapticBest.Response:
        return self.ros.call(self.best_c, HapticBest.Request(run_id=run_id))

    def runs(self) -> HapticListRuns.Response:
        return self.ros.call(self.list_c, HapticListRuns.Request())


def step_both(c: Clients, run_id: str, core, n: int) -> None:
    """n ask/tell rounds through ROS and on the core explorer, asserting equal suggestions."""
    for _ in range(n):
        asked = c.ask(run_id)
        assert asked.success and not asked.done, asked.message
        x_core = core.ask()
        np.testing.assert_allclose(asked.x, x_core, rtol=0, atol=1e-12)
        told = c.tell(run_id, asked.x, q_v(asked.x))
        core.tell(x_core, q_v(x_core))
        assert told.success and told.accepted, told.message
        assert told.n_observed == core.n_observed


@pytest.mark.timeout(60)
def test_bo_run_matches_the_core_and_survives_a_restart(ros, tmp_path: Path) -> None:
    first = server(ros, tmp_path)
    c = Clients(ros)
    created = c.new_run(method="BO", run_id="bottle-1", n_probes=14, seed=3)
    assert created.success, created.message
    assert (created.run_id, created.method, created.n_probes) == ("bottle-1", "bo", 14)
    assert (tmp_path / "bottle-1.json").is_file()
    core = BayesOpt(bounds=BOX, n_probes=14, n_initial=10, xi=0.02, seed=3)

    step_both(c, "bottle-1", core, 11)  # the Latin-hypercube design and one GP step
    mid = c.best("bottle-1")  # asking for the best must not change the later suggestions
    assert mid.success and mid.n_observed == 11 and mid.criterion == "posterior mean"
    pending = c.ask("bottle-1")
    assert pending.success and pending.n_observed == 11
    np.testing.assert_allclose(pending.x, core.ask(), rtol=0, atol=1e-12)

    stop(ros, first)  # a server restart between a suggestion and its tell
    server(ros, tmp_path)
    again = c.ask("bottle-1")
    assert again.success, again.message
    assert again.x.tolist() == pending.x.tolist() and again.n_observed == 11
    listed = c.runs()
    assert [(r.run_id, r.method, r.n_observed, r.has_pending) for r in listed.runs] == [
        ("bottle-1", "bo", 11, True)]
    np.testing.assert_allclose(listed.runs[0].bounds, BOUNDS)

    c.tell("bottle-1", again.x, q_v(again.x))
    core.tell(core.ask(), q_v(again.x))
    step_both(c, "bottle-1", core, 2)
    done = c.ask("bottle-1")
    assert done.success and done.done and len(done.x) == 0 and done.n_observed == 14
    best, expected = c.best("bottle-1"), core.best_point()
    assert best.success and best.criterion == "posterior mean" == expected.criterion
    np.testing.assert_allclose(best.x, expected.x, rtol=0, atol=1e-12)
    assert best.score == pytest.approx(expected.score, rel=1e-9)
    assert best.index == expected.index and best.n_observed == 14
    assert q_v(best.x) > 0.5 * 30.0  # the recommendation sits on the peak's upper half
    refused = c.tell("bottle-1", best.x, 1.0)
    assert not refused.success and refused.message.startswith("run_id")


@pytest.mark.timeout(60)
def test_ubo_and_grid_runs(ros) -> None:
    server(ros, None)
    c = Clients(ros)
    ubo = c.new_run(method="ubo", input_noise_cov=COV, n_probes=12, seed=1)
    assert ubo.success, ubo.message
    core = UnscentedBayesOpt(bounds=BOX, input_noise_cov=np.reshape(COV, (2, 2)), n_probes=12,
                             seed=1)
    step_both(c, ubo.run_id, core, 12)
    best, expected = c.best(ubo.run_id), core.best_point()
    assert best.criterion == "unscented posterior mean"
    np.testing.assert_allclose(best.x, expected.x, rtol=0, atol=1e-12)
    assert best.score == pytest.approx(expected.score, rel=1e-9)

    grid = c.new_run(method="grid", n_probes=8, seed=2)
    assert grid.success and grid.n_probes == 8
    core_grid = UniformGrid(bounds=BOX, n_probes=8, seed=2)
    step_both(c, grid.run_id, core_grid, 8)
    metrics = [q_v(x) for x in core_grid.X_]
    best = c.best(grid.run_id)
    assert best.criterion == "best observation"
    assert best.observed == pytest.approx(max(metrics)) == pytest.approx(best.score)
    np.testing.assert_allclose(best.x, core_grid.X_[int(np.argmax(metrics))])
    assert c.ask(grid.run_id).done

    default = c.new_run(method="uniform")  # 0 probes: the paper's 50
    assert default.success and default.n_probes == 50 and default.method == "grid"
    runs = {r.run_id: r for r in c.runs().runs}
    assert set(runs) == {ubo.run_id, grid.run_id, default.run_id}
    assert runs[grid.run_id].done and runs[grid.run_id].n_observed == 8
    assert not runs[default.run_id].done and runs[default.run_id].n_probes == 50


@pytest.mark.timeout(60)
def test_bad_requests_name_the_field_and_the_node_keeps_serving(ros, tmp_path: Path) -> None:
    (tmp_path / "broken.json").write_text("{not json")
    server(ros, tmp_path)
    c = Clients(ros)
    listed = c.runs()
    assert listed.success and not listed.runs
    assert len(listed.load_errors) == 1 and listed.load_errors[0].startswith("broken: ")

    def refused(answer, field: str) -> None:
        assert not answer.success
        assert answer.message.startswith(field), answer.message

    refused(c.new_run(method="simplex"), "method")
    refused(c.new_run(method="bo", bounds=[0.3, 0.4]), "bounds")
    refused(c.new_run(method="bo", bounds=[0.4, 0.3, 0.0, 0.1]), "bounds")
    refused(c.new_run(method="bo", bounds=[0.3, float("nan"), 0.0, 0.1]), "bounds")
    refused(c.new_run(method="ubo", input_noise_cov=[1e-4, 0.0, 0.0, -1e-4]), "input_noise_cov")
    refused(c.new_run(method="ubo", input_noise_cov=[1e-4, 0.0]), "input_noise_cov")
    refused(c.new_run(method="grid", n_probes=5000), "n_probes")
    refused(c.new_run(method="grid", run_id="../escape"), "run_id")
    refused(c.new_run(method="grid", run_id="r" * 300), "run_id")  # was "File name too long"
    assert not c.runs().runs  # and no run that fails on every ask

    run = c.new_run(method="grid", run_id="r1", n_probes=4)
    assert run.success, run.message
    refused(c.new_run(method="grid", run_id="r1"), "run_id")  # taken
    refused(c.best("r1"), "run_id")  # nothing observed yet
    for rid in ("nope", ""):
        refused(c.ask(rid), "run_id")
        refused(c.tell(rid, [0.35, 0.0], 1.0), "run_id")
        refused(c.best(rid), "run_id")
    x = c.ask("r1").x
    refused(c.tell("r1", [0.50, 0.0], 1.0), "x")  # outside the bounds
    refused(c.tell("r1", [0.35], 1.0), "x")
    refused(c.tell("r1", [0.35, float("inf")], 1.0), "x")
    refused(c.tell("r1", x, float("nan")), "metric")
    refused(c.tell("r1", x, -0.5), "metric")
    refused(c.ros.call(c.metric_c, HapticMetric.Request(mu=-1.0)), "mu")

    assert c.ask("r1").x.tolist() == x.tolist()  # nothing was recorded, the same probe waits
    told = c.tell("r1", x, 2.5)
    assert told.success and told.n_observed == 1 and told.best_score == 2.5
    assert c.runs().runs[0].n_observed == 1


def tactile(forces, points=(), normals=(), finger=()) -> TactileState:
    names = ["thumb", "index", "middle", "ring"][: len(forces)]
    return TactileState(
        fingers=names,
        forces=[Vector3(x=float(f[0]), y=float(f[1]), z=float(f[2])) for f in forces],
        in_contact=[bool(np.linalg.norm(f) > 0) for f in forces],
        contact_finger=list(finger),
        contact_points=[Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points],
        contact_normals=[Vector3(x=float(n[0]), y=float(n[1]), z=float(n[2])) for n in normals],
    )


@pytest.mark.timeout(60)
def test_metric_matches_the_wrench_space_core(ros) -> None:
    server(ros, None)
    c = Clients(ros)

    def metric(state: TactileState, mu: float = 0.0) -> HapticMetric.Response:
        return c.ros.call(c.metric_c, HapticMetric.Request(state=state, mu=mu))

    # three orthogonal 3 N forces: Q_v is the tetrahedron 3^3 / 6
    answer = metric(tactile([[3, 0, 0], [0, 3, 0], [0, 0, 3], [0, 0, 0]]))
    assert answer.success and answer.n_contacts == 3
    assert answer.q_v == pytest.approx(4.5, rel=1e-12)
    assert "no contact points" in answer.reason and answer.gws_volume == 0.0

    # four fingertips around a 6 cm object: forces and contacts of a closing hand
    h = 0.03
    points = np.array([[h, 0, 0.01], [-h, 0.01, 0.0], [0, h, -0.01], [0.005, -h, 0.0]])
    normals = -points / np.linalg.norm(points, axis=1, keepdims=True)
    forces = 4.0 * normals + np.array([[0, 0, 1.0], [0, 0.5, 1.0], [0.3, 0, 1.0], [0, 0, 1.2]])
    answer = metric(tactile(forces, points, normals, range(4)))
    assert answer.success, answer.message
    assert answer.n_contacts == 4 and answer.n_contact_points == 4
    assert answer.q_v == pytest.approx(force_wrench_space_volume(forces), rel=1e-12)
    assert answer.q_v > 1.0
    gws = grasp_wrench_space(points, normals, mu=0.5, n_edges=8)
    assert gws.force_closure and answer.force_closure and answer.reason == ""
    assert answer.gws_epsilon == pytest.approx(gws.epsilon, rel=1e-12) and gws.epsilon > 0
    assert answer.gws_volume == pytest.approx(gws.volume, rel=1e-12)
    assert answer.torque_scale_m == pytest.approx(gws.torque_scale)
    slippery = metric(tactile(forces, points, normals, range(4)), mu=0.1)
    assert slippery.gws_epsilon == pytest.approx(
        grasp_wrench_space(points, normals, mu=0.1).epsilon, rel=1e-12)
    assert slippery.gws_epsilon < answer.gws_epsilon

    # only thumb and index touch: 0 and the reason, though their contact points are given
    two = forces.copy()
    two[2:] = 0.0
    answer = metric(tactile(two, points, normals, range(4)))
    assert answer.success and answer.q_v == 0.0 and answer.n_contacts == 2
    assert answer.reason == "fewer than 3 fingertip contacts (2)"
    assert answer.gws_epsilon == 0.0 and not answer.force_closure

    bad = tactile(forces, points, normals, range(4))
    bad.forces = bad.forces[:3]
    answer = metric(bad)
    assert not answer.success and answer.message.startswith("state.forces")
    bad = tactile(forces, points, normals, range(4))
    bad.forces[1] = Vector3(x=float("nan"))
    assert metric(bad).message.startswith("state.forces")
    bad = tactile(forces, points, normals, [0, 1, 2, 7])
    assert metric(bad).message.startswith("state.contact_finger")
    bad = tactile(forces, points, normals[:3], range(4))
    assert metric(bad).message.startswith("state.contact_points")
    huge = metric(tactile(1e300 * forces, points, normals, range(4)))  # Q_v was nan, success
    assert not huge.success and huge.message.startswith("state.forces"), huge.message
    far = metric(tactile(forces, 1e300 * points, normals, range(4)))  # torque scale was inf
    assert not far.success and far.message.startswith("state.contact_points"), far.message
    assert metric(tactile(forces, points, normals, range(4))).success  # still serving


def test_parameter_file_and_bad_parameters(ros, tmp_path: Path) -> None:
    values = yaml.safe_load((REPO / "config" / "haptic.yaml").read_text())
    params = dict(values["haptic_explorer"]["ros__parameters"])
    params["run_store_dir"] = str(tmp_path / "runs")
    node = server(ros, None, **{k: v for k, v in params.items() if k != "use_sim_time"})
    assert node.config.default_n_probes == 50 and (tmp_path / "runs").is_dir()
    with pytest.raises(ValueError, match="default_input_noise_cov"):
        HapticExplorer(context=ros.context, parameter_overrides=[
            Parameter("run_store_dir", value=""),
            Parameter("default_input_noise_cov", value=[1.0, 2.0])])
    with pytest.raises(ValueError, match="min_force_n"):
        HapticExplorer(context=ros.context, parameter_overrides=[
            Parameter("run_store_dir", value=""), Parameter("min_force_n", value=-1.0)])
