"""regrasp_planner through ROS: plans on the saved and the geometric model, and refusals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import PlanRegrasp

from regrasp_cell.nodes.regrasp_planner import RegraspPlanner, RegraspPlannerConfig
from regrasp_cell.regrasp import ConditionalKDE, GeometricModel, KDEBayesClassifier
from regrasp_cell.regrasp.models import FitSummary, RegraspModels
from regrasp_cell.regrasp.planner import CostGoal, GoalRegion, evaluate_plan, plan_regrasps
from regrasp_cell.regrasp.synthetic import make_regrasp_data
from regrasp_cell.regrasp.task import ActionSpace
from regrasp_cell.regrasp.transition import GeometricTransition, LearnedTransition

REPO = Path(__file__).resolve().parents[3]
GOAL = [0.0, -10.0, 0.0]
TOLERANCE = [8.0, 6.0, 0.2]


def saved_models(folder: Path, seed: int) -> RegraspModels:
    """A small bundle with fixed bandwidths (no search), saved as the model server saves."""
    data = make_regrasp_data(400, seed=seed, d_range=(0.0, 60.0), z_range=(15.0, 60.0))
    g = data.grasped
    models = RegraspModels()
    models.in_hand = KDEBayesClassifier(bandwidth=[6.0, 8.0]).fit(data.s, data.a, g)
    models.conditional = ConditionalKDE(bandwidth=[3.0, 5.0, 8.0]).fit(
        data.s[g], data.a[g], data.s_next[g])
    models.summary = FitSummary(len(data.s), int(g.sum()), int((~g).sum()), 0, [], [], [],
                                0.0, False)
    models.save(folder)
    return RegraspModels.load(folder)


def planner(ros, model_path: Path, **overrides) -> RegraspPlanner:
    return ros.add(RegraspPlanner(context=ros.context, parameter_overrides=[
        Parameter("model_path", value=str(model_path)),
        *(Parameter(k, value=v) for k, v in overrides.items())]))


def request(**fields) -> PlanRegrasp.Request:
    values = {"states": [2.0, 1.0, 0.3], "goal": GOAL, "goal_tolerance": TOLERANCE,
              "max_regrasps": 2, "success_threshold": 0.3,
              "model": PlanRegrasp.Request.DATA_DRIVEN, **fields}
    return PlanRegrasp.Request(**values)


def test_plans_on_the_saved_model_and_follows_a_new_save(ros, tmp_path: Path) -> None:
    folder = tmp_path / "model"
    models = saved_models(folder, seed=3)
    node = planner(ros, folder)
    client = ros.node("user").create_client(PlanRegrasp, "/regrasp_planner/plan")
    answer = ros.call(client, request())
    assert answer.success, answer.message
    expected = plan_regrasps(LearnedTransition(models), [2.0, 1.0, 0.3],
                             GoalRegion(*GOAL, *TOLERANCE), max_regrasps=2,
                             success_threshold=0.3, space=node.config.space(),
                             config=node.config.planner(), guard=node.guard)
    np.testing.assert_allclose(answer.actions, expected.actions.ravel())
    assert answer.success_probability == pytest.approx(expected.success_probability)
    k = len(answer.actions) // 3
    assert 1 <= k <= 2 and len(answer.expected_states) == 3 * k
    assert len(answer.held_probability) == len(answer.step_success_probability) == k
    assert answer.meets_threshold == (answer.success_probability >= 0.3)
    assert (answer.reason == "") == answer.meets_threshold
    # a new model saved by the server is the one the next plan uses
    newer = saved_models(folder, seed=11)
    again = ros.call(client, request())
    replanned = plan_regrasps(LearnedTransition(newer), [2.0, 1.0, 0.3],
                              GoalRegion(*GOAL, *TOLERANCE), max_regrasps=2,
                              success_threshold=0.3, space=node.config.space(),
                              config=node.config.planner(), guard=node.guard)
    assert replanned.success_probability != pytest.approx(expected.success_probability)
    assert again.success_probability == pytest.approx(replanned.success_probability)
    np.testing.assert_allclose(again.actions, replanned.actions.ravel())


def test_geometric_plan_needs_no_model_and_reports_a_reason(ros, tmp_path: Path) -> None:
    planner(ros, tmp_path / "none")
    client = ros.node("user").create_client(PlanRegrasp, "/regrasp_planner/plan")
    geometric = PlanRegrasp.Request.GEOMETRIC
    answer = ros.call(client, request(model=geometric, success_threshold=0.9))
    assert answer.success and answer.meets_threshold, answer.message
    geo = GeometricModel(c_mm=30.0, g_mm=15.0)
    ev = evaluate_plan(GeometricTransition(geo), [2.0, 1.0, 0.3],
                       GoalRegion(*GOAL, *TOLERANCE), np.reshape(answer.actions, (-1, 3)),
                       n_particles=1, rng=np.random.default_rng(0))
    assert ev.success_probability == 1.0
    np.testing.assert_allclose(answer.expected_states, ev.expected_states.ravel())
    # an unreachable goal: no plan, and the reason says so
    far = ros.call(client, request(model=geometric, goal=[200.0, 0.0, 0.0]))
    assert far.success and not far.meets_threshold
    assert "threshold" in far.reason and far.success_probability == 0.0


@pytest.mark.parametrize(("fields", "field"), [
    ({"states": [1.0, 2.0]}, "states"),
    ({"states": [0.0, math.nan, 0.0]}, "states"),
    ({"states": [0.0, 0.0, 1.2]}, "states"),
    ({"goal": [0.0, 0.0]}, "goal"),
    ({"goal_tolerance": [1.0, 0.0, 0.1]}, "goal_tolerance"),
    ({"max_regrasps": 9}, "max_regrasps"),
    ({"success_threshold": 1.5}, "success_threshold"),
    ({"action_low": [0.0, 0.0, 0.0]}, "action_low, action_high"),
    ({"action_high": [1.0, 2.0]}, "action_high"),
    ({"model": 7}, "model"),
    ({}, "model"),  # data-driven, but no saved model
    ({"model": PlanRegrasp.Request.SIMULATOR}, "model"),  # no saved simulator model
    ({"goal_type": 4}, "goal_type"),
    ({"goal_type": 1, "cost_centre": [0.0, 1.0], "cost_weights": [1.0, 1.0, 1.0],
      "cost_threshold": 1.0}, "cost_centre"),
    ({"goal_type": 1, "cost_centre": [0.0, 1.0, 0.0], "cost_weights": [1.0, -1.0, 1.0],
      "cost_threshold": 1.0}, "cost_weights"),
    ({"goal_type": 1, "cost_centre": [0.0, 1.0, 0.0], "cost_weights": [0.0, 0.0, 0.0],
      "cost_threshold": 1.0}, "cost_weights"),
    ({"goal_type": 1, "cost_centre": [0.0, 1.0, 0.0], "cost_weights": [1.0, 1.0, 1.0]},
     "cost_threshold"),  # the default threshold 0 is no goal
    ({"action_low": [20.0, 15.0, 1.5], "action_high": [40.0, 16.0, 1.57],
      "model": PlanRegrasp.Request.RANDOM}, "action_low, action_high"),  # none feasible
])
def test_bad_requests_are_refused_naming_the_field(ros, tmp_path: Path, fields, field) -> None:
    planner(ros, tmp_path / "none")
    client = ros.node("user").create_client(PlanRegrasp, "/regrasp_planner/plan")
    answer = ros.call(client, request(**fields))
    assert not answer.success
    assert answer.message.startswith(f"{field}:"), answer.message


def test_the_parameter_file_is_the_nodes_config(ros) -> None:
    values = yaml.safe_load((REPO / "config" / "regrasp_planner.yaml").read_text())
    params = values["regrasp_planner"]["ros__parameters"]
    node = ros.add(RegraspPlanner(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()]))
    assert {k: getattr(node.config, k) for k in params} == params
    assert node.config.space() == ActionSpace()
    for name, value in (("max_regrasps", 0), ("beam_width", 0), ("action_low", [0.0])):
        with pytest.raises(ValueError, match=name):
            RegraspPlannerConfig(**{name: value})


def test_every_variant_plans_with_the_guard_and_fresh_candidates(ros, tmp_path: Path) -> None:
    folder, nominal = tmp_path / "model", tmp_path / "nominal"
    saved_models(folder, seed=3)
    simulated = saved_models(nominal, seed=5)
    node = planner(ros, folder, simulator_model_path=str(nominal))
    assert node.guard is not None
    client = ros.node("user").create_client(PlanRegrasp, "/regrasp_planner/plan")
    start = [-5.0, 8.0, -0.3]
    far = [-15.0, -20.0, -0.3]
    for model in (PlanRegrasp.Request.DATA_DRIVEN, PlanRegrasp.Request.GEOMETRIC,
                  PlanRegrasp.Request.SIMULATOR, PlanRegrasp.Request.RANDOM):
        for seed in (-1, 0, 7):
            answer = ros.call(client, request(model=model, states=start, goal=far,
                                              max_regrasps=3, candidate_seed=seed))
            assert answer.success, answer.message
            actions = np.reshape(answer.actions, (-1, 3))
            assert actions.shape[0] >= 1 and node.guard.feasible(actions).all()
    # the simulator variant is the planner on the nominal-world model, with the given seed
    answer = ros.call(client, request(model=PlanRegrasp.Request.SIMULATOR, states=start,
                                      goal=far, max_regrasps=3, candidate_seed=7))
    expected = plan_regrasps(LearnedTransition(simulated), start, GoalRegion(*far, *TOLERANCE),
                             max_regrasps=3, success_threshold=0.3, space=node.config.space(),
                             config=node.config.planner(), guard=node.guard, candidate_seed=7)
    np.testing.assert_allclose(answer.actions, expected.actions.ravel())
    # a new candidate seed: new candidates, so (here) another first action
    firsts = {tuple(ros.call(client, request(states=start, goal=far, max_regrasps=3,
                                             candidate_seed=seed)).actions[:3])
              for seed in range(4)}
    assert len(firsts) == 4
    # random: one action, no prediction
    rand = ros.call(client, request(model=PlanRegrasp.Request.RANDOM, candidate_seed=3))
    assert len(rand.actions) == 3 and math.isnan(rand.success_probability)
    assert not rand.meets_threshold and rand.reason


def test_a_cost_goal_is_planned_as_the_core_planner_plans_it(ros, tmp_path: Path) -> None:
    node = planner(ros, tmp_path / "none")
    client = ros.node("user").create_client(PlanRegrasp, "/regrasp_planner/plan")
    fields = {"model": PlanRegrasp.Request.GEOMETRIC, "goal_type": PlanRegrasp.Request.GOAL_COST,
              "goal": [], "goal_tolerance": [], "cost_centre": GOAL,
              "cost_weights": [1 / 64.0, 1 / 36.0, 0.0], "cost_threshold": 1.0}
    answer = ros.call(client, request(**fields))
    assert answer.success, answer.message
    cost = CostGoal(GOAL, [1 / 64.0, 1 / 36.0, 0.0], 1.0)
    expected = plan_regrasps(GeometricTransition(GeometricModel(c_mm=30.0, g_mm=15.0)),
                             [2.0, 1.0, 0.3], cost, max_regrasps=2, success_threshold=0.3,
                             space=node.config.space(), config=node.config.planner(),
                             guard=node.guard)
    assert expected.success_probability == 1.0 and answer.meets_threshold
    np.testing.assert_allclose(answer.actions, expected.actions.ravel())
    assert cost.contains(np.reshape(answer.expected_states, (-1, 3))[-1:])[0]
