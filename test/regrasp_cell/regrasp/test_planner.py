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
    GoalRegion,
    PlannerConfig,
    candidate_actions,
    evaluate_plan,
    plan_regrasps,
)
from regrasp_cell.regrasp.task import ActionSpace
from regrasp_cell.regrasp.transition import GeometricTransition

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
