"""Grasp-and-drop accounting (paper 001, 5.1-5.2): error classes, eq. 17/18, the protocol's
resume replay, the planner's collision check (the FSM table: test_grasp_drop_trials.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasp_density import grasp_drop as gd
from grasp_density.grasp_drop import Outcome


def test_error_classes_follow_section_5_1():
    assert [gd.error_class(o) for o in (Outcome.SUCCESS, Outcome.EMPTY, Outcome.COLLISION,
                                        Outcome.DROPPED)] == ["s", "e_r", "e_r", "e_r"]
    assert gd.error_class(Outcome.PLANNER_COLLISION) == "e_p"
    # pose failures, no IK solution at all, respawns and cell failures are logged, not counted
    for outcome in (Outcome.POSE_FAILED, Outcome.UNREACHABLE, Outcome.NO_PATH,
                    Outcome.RESPAWNED, Outcome.FAILED):
        assert gd.error_class(outcome) == ""
    with pytest.raises(ValueError, match="outcome"):
        gd.error_class("grasped")


def test_rates_match_the_papers_pan_row():
    # Fig. 15, pan, initial densities: s 200, e_r 370, e_p 1631 -> r_rp 0.091, r_r 0.351
    c = gd.count([Outcome.SUCCESS] * 200 + [Outcome.EMPTY] * 300 + [Outcome.DROPPED] * 70
                 + [Outcome.PLANNER_COLLISION] * 1631 + [Outcome.POSE_FAILED] * 9
                 + [Outcome.UNREACHABLE] * 4)
    assert (c.s, c.e_r, c.e_p, c.uncounted) == (200, 370, 1631, 13)
    assert c.r_rp == pytest.approx(200 / 2201) and round(c.r_rp, 3) == 0.091
    assert c.r_r == pytest.approx(200 / 570) and round(c.r_r, 3) == 0.351


def test_rates_without_trials_are_nan_not_zero():
    assert math.isnan(gd.Counts().r_rp) and math.isnan(gd.Counts().r_r)
    only_ep = gd.count([Outcome.PLANNER_COLLISION] * 3)
    assert only_ep.r_rp == 0.0 and math.isnan(only_ep.r_r)


def _phases() -> list[gd.Phase]:
    return gd.protocol(["pan", "knife"], {"initial": 3, "empirical": 2, "best": 1},
                       with_demo=False, attempts_factor=2.0)


def test_protocol_orders_phases_per_object_and_bounds_attempts():
    phases = _phases()
    assert [(p.object, p.mode, p.target, p.max_attempts) for p in phases] == [
        ("pan", "initial", 3, 6), ("pan", "empirical", 2, 4), ("pan", "best", 1, 2),
        ("knife", "initial", 3, 6), ("knife", "empirical", 2, 4), ("knife", "best", 1, 2)]
    demo = gd.protocol(["pan"], {"initial": 1, "demo": 1, "empirical": 1}, with_demo=True,
                       attempts_factor=1.0)
    assert [p.mode for p in demo] == ["initial", "demo", "empirical"]
    with pytest.raises(ValueError, match="trials"):
        gd.protocol(["pan"], {"initial": 0}, with_demo=False, attempts_factor=1.0)


def test_locate_counts_only_counted_trials_towards_a_phase():
    phases = _phases()
    outcomes = [Outcome.POSE_FAILED, Outcome.SUCCESS, Outcome.UNREACHABLE,
                Outcome.PLANNER_COLLISION]
    pos = gd.locate(phases, outcomes)
    assert pos.phase == 0 and (pos.counts.s, pos.counts.e_p, pos.counts.uncounted) == (1, 1, 2)
    pos = gd.locate(phases, [*outcomes, Outcome.EMPTY])  # third counted trial ends the phase
    assert pos.phase == 1 and pos.counts == gd.Counts() and pos.successes_in_source == 1


def test_locate_ends_a_phase_after_max_attempts_and_skips_unfittable_objects():
    phases = _phases()
    # six uncounted trials end the pan's initial phase with no success: no empirical density
    # can be fitted, so its empirical and best phases are skipped
    pos = gd.locate(phases, [Outcome.UNREACHABLE] * 6)
    assert pos.phase == 3 and phases[pos.phase].object == "knife"


def test_locate_moves_forward_and_finishes():
    rng = np.random.default_rng(3)
    phases = _phases()
    # the grasp outcomes of section 5.1 (a fault of the cell is none of them)
    outcomes = list(rng.choice([o for o in gd.OUTCOMES if o is not Outcome.FAULT], size=60))
    walk = [gd.locate(phases, outcomes[:k]).phase for k in range(len(outcomes) + 1)]
    assert walk == sorted(walk)  # phases only move forward
    assert walk[-1] == len(phases)  # 60 trials finish this small protocol
    # every phase but a skipped one holds exactly its target of counted trials or its cap
    for k, phase in enumerate(phases):
        held = [o for o, w in zip(outcomes, walk[:-1], strict=True) if w == k]
        c = gd.count(held)
        assert c.counted == phase.target or c.counted + c.uncounted == phase.max_attempts


def _top_down(x_m: float, y_m: float, z_m: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [x_m, y_m, z_m]
    return T


def test_planner_reports_floor_and_object_collisions():
    rng = np.random.default_rng(0)
    # a 20 mm wide, 10 mm high bar along x lying on the floor at the origin
    bar = np.column_stack([rng.uniform(-0.1, 0.1, 3000), rng.uniform(-0.01, 0.01, 3000),
                           rng.uniform(0.0, 0.01, 3000)])
    planner = gd.GraspPlanner(bar, floor_z_m=-0.01)
    # fingers close along y across the bar, tips 5 mm above the floor: free
    across = planner.check(np.eye(4), [_top_down(0.0, 0.0, 0.015)])
    assert not across.collision and across.floor_clearance_m == pytest.approx(0.015, abs=1e-6)
    # same grasp 30 mm lower: the fingertips are 15 mm under the floor, 5 mm under the planner's
    low = planner.check(np.eye(4), [_top_down(0.0, 0.0, -0.015)])
    assert low.collision and "floor" in low.reason
    # fingers closing along the bar (turned by 90 deg): a finger lands on the bar
    T = _top_down(0.0, 0.0, 0.015)
    T[:3, :3] = T[:3, :3] @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    along = planner.check(np.eye(4), [T])
    assert along.collision and along.object_points > 0 and "object points" in along.reason


def test_geometry_helpers():
    T = _top_down(0.5, 0.0, 0.1)
    T_obj = _top_down(0.4, 0.1, 0.0)
    assert T_obj @ gd.object_frame(T_obj, T) == pytest.approx(T)
    drop = gd.drop_pose(np.random.default_rng(1), (0.5, 0.0), 0.05, 0.5)
    assert drop[2, 3] == 0.5 and abs(drop[0, 3] - 0.5) <= 0.05 and drop[2, 2] == -1.0
    assert gd.in_workspace([0.5, 0.0, 0.0], [0.2, -0.3, -0.1], [0.8, 0.3, 0.3])
    assert not gd.in_workspace([0.9, 0.0, 0.0], [0.2, -0.3, -0.1], [0.8, 0.3, 0.3])


def _fake_planner(colliding: set[int]):
    """A collision check that collides for `colliding` candidates and logs what it was asked."""
    asked: list[int] = []

    def check(k: int) -> gd.PlanCheck:
        asked.append(k)
        hit = k in colliding
        return gd.PlanCheck(hit, f"candidate {k} collides" if hit else "collision-free",
                            5 * hit, 0.01)

    return check, asked


def test_best_achievable_submits_by_decreasing_density_and_executes_the_first_feasible():
    # densities deliberately unsorted: step iii must order them itself
    densities = [0.2, 0.9, 0.5, 0.7, 0.1, 0.8]
    reachable = [True, True, True, False, True, True]
    check, asked = _fake_planner(colliding={1, 5})
    choice = gd.choose_grasp(densities, reachable, check)
    # order by density: 1 (0.9), 5 (0.8), 3 (0.7, no IK: never submitted), 2 (0.5) ...
    assert asked == [1, 5, 2] and choice.submitted == (1, 5, 2)
    assert (choice.index, choice.outcome) == (2, "")
    assert choice.rejected == 3  # two planner collisions and one without IK solution before it
    assert not choice.check.collision
    # the densest candidate feasible: executed, nothing rejected, nothing else asked
    check, asked = _fake_planner(colliding=set())
    choice = gd.choose_grasp(densities, reachable, check)
    assert (choice.index, choice.rejected, asked) == (1, 0, [1])


def test_best_achievable_is_e_p_when_every_reachable_candidate_collides():
    densities = [0.3, 0.6, 0.9, 0.1]
    check, asked = _fake_planner(colliding={0, 1, 2, 3})
    choice = gd.choose_grasp(densities, [True, True, False, True], check)
    assert asked == [1, 0, 3]  # every reachable one, in density order
    assert choice.outcome == Outcome.PLANNER_COLLISION and gd.error_class(choice.outcome) == "e_p"
    assert (choice.index, choice.rejected) == (1, 1)  # the densest reachable; 2 had no IK
    assert choice.check.reason == "candidate 1 collides"
    # nothing reachable: not counted, the planner is never asked
    check, asked = _fake_planner(colliding=set())
    choice = gd.choose_grasp(densities, [False] * 4, check)
    assert (choice.outcome, choice.index, choice.rejected, asked) == (
        Outcome.UNREACHABLE, -1, 4, [])
    assert gd.error_class(choice.outcome) == ""
    # one random sample (initial, empirical): the same rule with one candidate
    check, _ = _fake_planner(colliding={0})
    assert gd.choose_grasp([0.4], [True], check).outcome == Outcome.PLANNER_COLLISION
    for field, d, r in (("densities", [], []), ("densities", [math.nan], [True]),
                        ("reachable", [0.1, 0.2], [True])):
        with pytest.raises(ValueError, match=field):
            gd.choose_grasp(d, r, check)


def test_next_start_never_repeats_a_rejected_best_achievable_pose():
    start = gd.next_start
    for mode in ("initial", "demo", "empirical", "best"):
        for outcome in (Outcome.SUCCESS, Outcome.EMPTY, Outcome.COLLISION, Outcome.DROPPED,
                        Outcome.NO_PATH, Outcome.POSE_FAILED, Outcome.RESPAWNED, Outcome.FAILED):
            assert start(mode, outcome, redrop_best_rejections=True) is gd.Start.ESTIMATE
    # 5.1: a planner rejection leaves the object in place: step ii with the same estimate ...
    for mode in ("initial", "demo", "empirical"):
        for outcome in (Outcome.PLANNER_COLLISION, Outcome.UNREACHABLE):
            assert start(mode, outcome, redrop_best_rejections=True) is gd.Start.SAME_POSE
    # ... except best achievable, whose whole sorted draw was rejected there: re-drop first
    for outcome in (Outcome.PLANNER_COLLISION, Outcome.UNREACHABLE):
        assert start("best", outcome, redrop_best_rejections=True) is gd.Start.REDROP
        assert start("best", outcome, redrop_best_rejections=False) is gd.Start.SAME_POSE
    with pytest.raises(ValueError, match="mode"):
        start("random", Outcome.SUCCESS, redrop_best_rejections=True)
    with pytest.raises(ValueError, match="outcome"):
        start("best", "grasped", redrop_best_rejections=True)
