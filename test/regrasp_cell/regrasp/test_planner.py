"""Regrasp planning over the models (issue 24): known best plans, Monte Carlo probabilities."""

import itertools
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from regrasp_cell.regrasp import GeometricModel
from regrasp_cell.regrasp.planner import (
    CostGoal,
    FeasibilityGuard,
    GoalRegion,
    HandOutline,
    PlannerConfig,
    candidate_actions,
    evaluate_plan,
    plan_regrasps,
    uniform_action,
)
from regrasp_cell.regrasp.task import ActionSpace, platform_edge
from regrasp_cell.regrasp.transition import GeometricTransition
from regrasp_cell.sim.scene import SceneConfig

REPO = Path(__file__).resolve().parents[3]
SPACE = ActionSpace(d_mm=(0.0, 100.0), z_mm=(15.0, 60.0), alpha_rad=(0.0, math.pi / 2))
OFFSET_MM = 30.0
"""The synthetic models' action d sets y' = d - OFFSET_MM."""


class ReachModel:
    """Deterministic: the action sets y' = d - 30; the cube is held iff it moves at most
    reach_mm; x and theta stay."""

    def __init__(self, reach_mm: float) -> None:
        self.reach_mm = reach_mm

    def transition(self, s, a, rng):
        target = a[None, :, 0] - OFFSET_MM
        p = (np.abs(target - s[:, None, 1]) <= self.reach_mm).astype(float)
        s_next = np.repeat(s[:, None, :], a.shape[0], axis=1)
        s_next[:, :, 1] = target
        return p, s_next


class RiskyModel:
    """Deterministic s' as ReachModel; P(held) falls with the length of the move and with z."""

    def transition(self, s, a, rng):
        _, s_next = ReachModel(math.inf).transition(s, a, rng)
        move = np.abs(s_next[:, :, 1] - s[:, None, 1])
        return np.exp(-move / 40.0 - (a[None, :, 1] - 15.0) / 200.0), s_next


class NoisyModel:
    """Stochastic: y' = d - 30 + noise_mm N(0, 1), x' = x + noise; P(held) logistic in the
    length of the move."""

    def __init__(self, noise_mm: float) -> None:
        self.noise_mm = noise_mm

    def transition(self, s, a, rng):
        n, m = s.shape[0], a.shape[0]
        s_next = np.repeat(s[:, None, :], m, axis=1)
        s_next[:, :, 1] = a[None, :, 0] - OFFSET_MM + rng.normal(0, self.noise_mm, (n, m))
        s_next[:, :, 0] += rng.normal(0, self.noise_mm, (n, m))
        move = np.abs(s_next[:, :, 1] - s[:, None, 1])
        return 1.0 / (1.0 + np.exp((move - 30.0) / 8.0)), s_next


GOAL = GoalRegion(0.0, 40.0, 0.0, 5.0, 3.0, 0.2)


def test_a_goal_three_reaches_away_takes_three_regrasps():
    model = ReachModel(15.0)
    short = plan_regrasps(model, [0, 0, 0], GOAL, max_regrasps=2, success_threshold=0.5,
                          space=SPACE, config=PlannerConfig(n_actions=64))
    assert short.success_probability == 0.0 and not short.meets_threshold
    assert "at most 2 regrasps" in short.reason and "0.500" in short.reason
    # out of reach, the plan still leads towards the goal (for a cell that replans)
    assert short.actions.shape[0] == 2 and short.evaluation.expected_states[-1, 1] >= 25.0
    plan = plan_regrasps(model, [0, 0, 0], GOAL, max_regrasps=3, success_threshold=0.5,
                         space=SPACE, config=PlannerConfig(n_actions=64))
    assert plan.meets_threshold and plan.reason == ""
    assert plan.success_probability == 1.0 and plan.actions.shape == (3, 3)
    ys = plan.actions[:, 0] - OFFSET_MM
    assert np.all(np.abs(np.diff(np.r_[0.0, ys])) <= 15.0)
    assert abs(ys[-1] - GOAL.y_mm) <= GOAL.y_tol_mm
    np.testing.assert_allclose(plan.evaluation.expected_states[:, 1], ys)
    np.testing.assert_array_equal(plan.evaluation.held, [1.0, 1.0, 1.0])


def test_a_state_in_the_goal_needs_no_regrasp():
    plan = plan_regrasps(ReachModel(15.0), [1, 39, 0.1], GOAL, max_regrasps=3,
                         success_threshold=0.9, space=SPACE)
    assert plan.actions.shape == (0, 3) and plan.success_probability == 1.0
    assert plan.meets_threshold


def _exhaustive_best(model, candidates, k):
    best = 0.0
    for seq in itertools.product(range(len(candidates)), repeat=k):
        ev = evaluate_plan(model, [0, 0, 0], GOAL, candidates[list(seq)], n_particles=1,
                           rng=np.random.default_rng(0))
        best = max(best, ev.success_probability)
    return best


@pytest.mark.parametrize("beam_width", [16, 4])
def test_the_beam_finds_the_exhaustive_optimum(beam_width):
    config = PlannerConfig(n_actions=16, beam_width=beam_width, n_particles=1,
                           n_eval_particles=1, min_step_gain=0.0)
    candidates = candidate_actions(SPACE, 16, config.seed)
    model = RiskyModel()
    best = _exhaustive_best(model, candidates, 2)
    assert 0.2 < best < 1.0
    plan = plan_regrasps(model, [0, 0, 0], GOAL, max_regrasps=2, success_threshold=0.0,
                         space=SPACE, config=config)
    assert plan.success_probability == pytest.approx(best, abs=1e-12)


def _monte_carlo(model, s0, actions, goal, n, rng):
    """Episodes run one by one: drop with 1 - p, stop once in the goal."""
    successes = 0
    for _ in range(n):
        s = np.asarray(s0, dtype=float)[None, :]
        for a in actions:
            p, s_next = model.transition(s, a[None, :], rng)
            if rng.uniform() >= p[0, 0]:
                break
            s = s_next[:, 0]
            if goal.contains(s)[0]:
                successes += 1
                break
    return successes / n


def test_plan_probability_matches_monte_carlo():
    model = NoisyModel(noise_mm=4.0)
    actions = np.array([[52.0, 20.0, 0.3], [70.0, 20.0, 0.3], [69.0, 20.0, 0.3]])
    n = 4000
    ev = evaluate_plan(model, [0, 0, 0], GOAL, actions, n_particles=n,
                       rng=np.random.default_rng(1))
    mc = _monte_carlo(model, [0, 0, 0], actions, GOAL, n, np.random.default_rng(2))
    p = ev.success_probability
    assert 0.2 < p < 0.8
    assert abs(p - mc) < 4.0 * math.sqrt(2.0 * p * (1 - p) / n)
    assert np.all(np.diff(ev.reached) >= 0) and np.all(np.diff(ev.held) <= 0)


def test_planned_probability_is_the_fresh_evaluation_and_matches_monte_carlo():
    model = NoisyModel(noise_mm=4.0)
    config = PlannerConfig(n_eval_particles=4000)
    plan = plan_regrasps(model, [0, 0, 0], GOAL, max_regrasps=2, success_threshold=0.5,
                         space=SPACE, config=config)
    mc = _monte_carlo(model, [0, 0, 0], plan.actions, GOAL, 4000, np.random.default_rng(3))
    p = plan.success_probability
    assert len(plan.actions) == 2
    assert abs(p - mc) < 4.0 * math.sqrt(2.0 * p * (1 - p) / 4000)


def test_samples_of_s_spread_the_prediction():
    model = ReachModel(15.0)
    spread = np.column_stack([np.zeros(8), np.linspace(-20, 20, 8), np.zeros(8)])
    ev = evaluate_plan(model, spread, GOAL, [[45.0, 20, 0], [60.0, 20, 0], [70.0, 20, 0]],
                       n_particles=800, rng=np.random.default_rng(0))
    # y0 >= 0 (half the samples) can follow 15 -> 30 -> 40; the others drop on the first move
    assert ev.held[0] == pytest.approx(0.5, abs=0.06)
    assert ev.success_probability == pytest.approx(ev.held[0], abs=1e-12)


def test_geometric_plan_follows_the_geometric_rule():
    geo = GeometricModel(c_mm=30.0, g_mm=14.0)
    goal = GoalRegion(0.0, -10.0, 0.0, 6.0, 4.0, 0.1)
    plan = plan_regrasps(GeometricTransition(geo), [5.0, 2.0, 0.3], goal, max_regrasps=2,
                         success_threshold=0.9, space=ActionSpace())
    assert plan.meets_threshold
    s = np.array([[5.0, 2.0, 0.3]])
    for a, expected in zip(plan.actions, plan.evaluation.expected_states, strict=True):
        assert geo.predict_grasped(s, a[None])[0]
        s = geo.predict_s_next(s, a[None])
        np.testing.assert_allclose(expected, s[0], atol=1e-9)
    assert goal.contains(s)[0]


def test_theta_goal_is_symmetric_under_a_quarter_turn():
    goal = GoalRegion(0.0, 0.0, math.pi / 4 - 0.01, 1.0, 1.0, 0.05)
    assert goal.contains(np.array([[0.0, 0.0, -math.pi / 4 + 0.02]]))[0]
    assert not goal.contains(np.array([[0.0, 0.0, 0.0]]))[0]


@pytest.mark.parametrize(("call", "field"), [
    (lambda: GoalRegion(0, 0, 0, -1.0, 1, 1), "goal.x_tol_mm"),
    (lambda: GoalRegion(0, math.nan, 0, 1, 1, 1), "goal.y_mm"),
    (lambda: PlannerConfig(beam_width=0), "beam_width"),
    (lambda: plan_regrasps(ReachModel(1), [0, 0, 0], GOAL, max_regrasps=-1,
                           success_threshold=0.5, space=SPACE), "max_regrasps"),
    (lambda: plan_regrasps(ReachModel(1), [0, 0, 0], GOAL, max_regrasps=1,
                           success_threshold=1.5, space=SPACE), "success_threshold"),
    (lambda: plan_regrasps(ReachModel(1), [0, math.inf, 0], GOAL, max_regrasps=1,
                           success_threshold=0.5, space=SPACE), "s"),
])
def test_bad_input_names_the_field(call, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        call()


def test_the_planner_and_the_goal_trials_import_no_ros():
    code = ("import sys\nimport regrasp_cell.regrasp.planner, regrasp_cell.regrasp.transition, "
            "regrasp_cell.regrasp.goal_trials\n"
            "print([m for m in ('rclpy', 'regrasp_cell_interfaces', 'pybullet') "
            "if m in sys.modules])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.stdout.strip() == "[]", out.stderr


def test_candidates_fill_the_limits_and_a_fixed_coordinate_stays_fixed():
    space = ActionSpace(d_mm=(10.0, 50.0), z_mm=(30.0, 30.0), alpha_rad=(0.0, 1.0))
    a = candidate_actions(space, 32, seed=3)
    assert np.all(a[:, 1] == 30.0) and all(space.contains(row) for row in a)
    # a Sobol set: every eighth of the d range holds 4 of the 32
    np.testing.assert_array_equal(np.histogram(a[:, 0], bins=8, range=(10, 50))[0], 4)


def test_a_state_outside_the_goal_always_gets_a_regrasp():
    # the best plan's probability (1e-3) is below min_step_gain: still a plan, not "no regrasp"
    class Unlikely(RiskyModel):
        def transition(self, s, a, rng):
            p, s_next = super().transition(s, a, rng)
            return 1e-3 * p / p.max(), s_next

    plan = plan_regrasps(Unlikely(), [0, 0, 0], GOAL, max_regrasps=2, success_threshold=0.5,
                         space=SPACE, config=PlannerConfig(min_step_gain=0.01))
    assert plan.actions.shape[0] >= 1 and 0.0 < plan.success_probability < 0.01


PANDA = HandOutline(10.5, (-46.6, 7.2), 31.6, (-130.9, -39.0))
"""config/regrasp_planner.yaml's hand (the panda's collision meshes)."""


def _guard(hand=PANDA, *, approach_mm=60.0, lift_mm=80.0, clearance_mm=0.0):
    return FeasibilityGuard.for_edge(platform_edge(SceneConfig()), hand,
                                     clearance_mm=clearance_mm, approach_mm=approach_mm,
                                     lift_mm=lift_mm)


def test_the_guard_measures_the_hand_against_the_platform_top():
    guard = _guard()
    low = guard.lowest_over_platform([[30.0, 15.0, 0.0], [30.0, 15.0, math.pi / 2],
                                      [30.0, 40.0, math.pi / 2]])
    # top-down: the fingertips, 7.2 mm below the TCP; horizontal: the hand body's side,
    # 31.6 mm below it (over the platform: the body lies towards +E x)
    np.testing.assert_allclose(low, [15.0 - 7.2, 15.0 - 31.6, 40.0 - 31.6], atol=1e-9)
    np.testing.assert_array_equal(guard.feasible([[30.0, 15.0, 0.0], [30.0, 15.0, math.pi / 2],
                                                  [30.0, 40.0, math.pi / 2]]),
                                  [True, False, True])
    assert not _guard(clearance_mm=10.0).feasible([[30.0, 15.0, 0.0]])[0]


def test_the_guard_refuses_an_approach_that_sweeps_over_the_platform():
    # a small hand beyond the edge, below the top: clear where it grasps, but its horizontal
    # approach (alpha = pi/2: hand z points out of the platform) comes from over the platform
    hand = HandOutline(5.0, (-10.0, 5.0), 5.0, (-20.0, -11.0))
    a = [[-30.0, -3.0, math.pi / 2]]
    assert math.isinf(_guard(hand, approach_mm=1.0).lowest_over_platform(a)[0])
    assert _guard(hand, approach_mm=5.0).feasible(a)[0]
    assert _guard(hand, approach_mm=60.0).lowest_over_platform(a)[0] == pytest.approx(-8.0)


def test_guarded_candidates_are_feasible_and_as_many_as_asked():
    guard = _guard()
    space = ActionSpace()
    unguarded = candidate_actions(space, 32, 0)
    assert not guard.feasible(unguarded).all()  # the default limits hold infeasible actions
    a = candidate_actions(space, 32, 0, guard, rounds=8)
    assert a.shape == (32, 3) and guard.feasible(a).all()
    # only infeasible actions within the limits: no candidates, and the plan says why
    low = ActionSpace(d_mm=(20.0, 40.0), z_mm=(15.0, 16.0), alpha_rad=(1.5, 1.57))
    assert candidate_actions(low, 32, 0, guard, rounds=2).shape == (0, 3)
    plan = plan_regrasps(ReachModel(15.0), [0, 0, 0], GOAL, max_regrasps=2,
                         success_threshold=0.5, space=low, guard=guard,
                         config=PlannerConfig(candidate_rounds=2))
    assert plan.actions.shape == (0, 3) and "no candidate action is feasible" in plan.reason
    rng = np.random.default_rng(0)
    assert uniform_action(low, rng, guard, tries=50) is None
    draws = np.array([uniform_action(space, rng, guard, tries=50) for _ in range(200)])
    assert guard.feasible(draws).all()


def test_the_guard_keeps_plans_feasible_on_every_model():
    guard = _guard()
    geo = GeometricTransition(GeometricModel(c_mm=30.0, g_mm=15.0))
    goal = GoalRegion(-15.0, -20.0, -0.3, 8.0, 6.0, 0.2)
    for s in ([0.0, 0.0, 0.0], [5.0, -3.0, 0.2], [-4.0, 6.0, -0.3]):
        plan = plan_regrasps(geo, s, goal, max_regrasps=3, success_threshold=0.0,
                             space=ActionSpace(), guard=guard)
        assert plan.actions.shape[0] >= 1 and guard.feasible(plan.actions).all()


@pytest.mark.parametrize(("call", "field"), [
    (lambda: HandOutline(0.0, (-1.0, 1.0), 1.0, (-2.0, -1.0)), "finger_half_width_mm"),
    (lambda: HandOutline(1.0, (1.0, -1.0), 1.0, (-2.0, -1.0)), "finger_z_mm"),
    (lambda: HandOutline(1.0, (-1.0, 1.0), 1.0, (-2.0, math.nan)), "palm_z_mm"),
    (lambda: _guard(approach_mm=0.0), "approach_mm"),
    (lambda: _guard(clearance_mm=math.inf), "clearance_mm"),
    (lambda: PlannerConfig(candidate_rounds=0), "candidate_rounds"),
])
def test_bad_guard_settings_name_the_field(call, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        call()


def test_a_cost_goal_is_planned_into_like_a_box_of_its_threshold():
    # weights 1 / tol^2 on y only, threshold 1: the states with |y - 40| <= 3 (any x, theta)
    cost = CostGoal([0.0, 40.0, 0.0], [0.0, 1.0 / 9.0, 0.0], 1.0)
    assert cost.contains(np.array([[50.0, 42.9, 0.7], [0.0, 37.1, 0.0]])).all()
    assert not cost.contains(np.array([[0.0, 43.1, 0.0]]))[0]
    np.testing.assert_allclose(cost.cost(np.array([[0.0, 46.0, 0.0]])), [4.0])
    plan = plan_regrasps(ReachModel(15.0), [0, 0, 0], cost, max_regrasps=3,
                         success_threshold=0.5, space=SPACE, config=PlannerConfig(n_actions=64))
    assert plan.meets_threshold and plan.success_probability == 1.0
    assert plan.actions.shape == (3, 3)
    assert cost.contains(plan.evaluation.expected_states[-1:])[0]


def test_a_cost_goal_folds_theta_by_the_quarter_turn():
    cost = CostGoal([0.0, 0.0, math.pi / 4 - 0.01], [0.0, 0.0, 100.0], 0.25)
    assert cost.contains(np.array([[0.0, 0.0, -math.pi / 4 + 0.02]]))[0]
    assert not cost.contains(np.array([[0.0, 0.0, 0.0]]))[0]


@pytest.mark.parametrize(("call", "field"), [
    (lambda: CostGoal([0.0, 0.0], [1.0, 1.0, 1.0], 1.0), "goal.centre"),
    (lambda: CostGoal([0.0, 0.0, 0.0], [1.0, -1.0, 1.0], 1.0), "goal.weights"),
    (lambda: CostGoal([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 1.0), "goal.weights"),
    (lambda: CostGoal([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 0.0), "goal.threshold"),
    (lambda: CostGoal([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], math.nan), "goal.threshold"),
])
def test_bad_cost_goals_name_the_field(call, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        call()


def test_a_replan_with_a_new_candidate_seed_searches_new_candidates():
    class Recording(ReachModel):
        def __init__(self):
            super().__init__(15.0)
            self.actions = []

        def transition(self, s, a, rng):
            self.actions.append(a.copy())
            return super().transition(s, a, rng)

    def searched(candidate_seed):
        model = Recording()
        plan_regrasps(model, [0, 0, 0], GOAL, max_regrasps=1, success_threshold=0.5,
                      space=SPACE, candidate_seed=candidate_seed)
        return model.actions[0]  # the first call expands the root by every candidate

    fixed = searched(None)
    np.testing.assert_array_equal(fixed, candidate_actions(SPACE, 32, PlannerConfig().seed))
    first, again, other = searched(5), searched(5), searched(6)
    np.testing.assert_array_equal(first, again)  # the same seed: the same candidates
    for a, b in itertools.combinations([fixed, first, other], 2):
        assert not np.isin(a, b).any()  # fresh candidates: no action of one set in another
    # still a Sobol set over the limits: every eighth of the d range holds 4 of the 32
    np.testing.assert_array_equal(np.histogram(other[:, 0], bins=8, range=SPACE.d_mm)[0], 4)
    with pytest.raises(ValueError, match=r"^candidate_seed:"):
        searched(-1)
