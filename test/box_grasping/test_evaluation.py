"""Sec. IV helpers: placements, schedule, object/table split, baseline grasps; report math."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from box_grasping.evaluation import (
    SplitConfig,
    baseline_grasps,
    placements,
    spawn_height_m,
    split_object_environment,
    trial_schedule,
)
from box_grasping.report import (
    BEYOND_STROKE,
    TrialRow,
    paired_comparison,
    summarize,
    wilson_interval,
)
from regrasp_cell.sim.objects import object_names


def test_placements_are_seeded_in_range_and_independent_of_the_object_list_length():
    names = object_names("expert")
    assert len(names) == 21
    a = placements(names, 5, 0, (0.42, 0.58), (-0.12, 0.12))
    b = placements(names[:3], 5, 0, (0.42, 0.58), (-0.12, 0.12))
    assert len(a) == 105 and a[:15] == b
    xy = np.array([[p.x_m, p.y_m, p.yaw_rad] for p in a])
    assert (xy[:, 0] >= 0.42).all() and (xy[:, 0] <= 0.58).all()
    assert (np.abs(xy[:, 1]) <= 0.12).all() and (np.abs(xy[:, 2]) <= np.pi).all()
    assert np.ptp(xy[:, 2]) > 5.0  # yaw spans the circle
    assert placements(names, 5, 1, (0.42, 0.58), (-0.12, 0.12)) != a
    with pytest.raises(ValueError, match="x_range_m"):
        placements(names, 5, 0, (0.6, 0.4), (-0.1, 0.1))


def test_schedule_gives_both_methods_the_same_placement():
    methods = ["expert", "baseline"]
    got = [trial_schedule(t, 105, methods) for t in range(210)]
    assert got[:4] == [(0, "expert"), (0, "baseline"), (1, "expert"), (1, "baseline")]
    assert sorted(k for k, m in got if m == "baseline") == list(range(105))
    with pytest.raises(ValueError):
        trial_schedule(210, 105, methods)


def test_spawn_height_puts_the_lowest_point_on_the_table():
    assert spawn_height_m("tennis_ball", clearance_m=0.0) == pytest.approx(0.0355, abs=2e-3)


def _scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    table = np.column_stack([rng.uniform(0.2, 0.8, 20000), rng.uniform(-0.4, 0.4, 20000),
                             rng.normal(0.0, 0.0005, 20000)])
    cube = rng.uniform([0.475, -0.025, 0.0], [0.525, 0.025, 0.05], (3000, 3))
    arm = rng.uniform([0.36, -0.04, 0.25], [0.44, 0.04, 0.4], (5000, 3))
    return table, cube, arm


def test_split_keeps_the_object_on_the_table_not_the_bigger_arm_above_it():
    rng = np.random.default_rng(0)
    table, cube, arm = _scene(rng)
    nan = np.full((100, 3), np.nan)
    obj, env, note = split_object_environment(np.vstack([table, cube, arm, nan]), SplitConfig())
    cube_kept = cube[cube[:, 2] > 0.006]
    assert abs(len(obj) - len(cube_kept)) < 20, note
    assert obj[:, 2].max() < 0.051 and np.abs(obj[:, :2].mean(axis=0) - [0.5, 0]).max() < 0.005
    assert len(env) > 0.95 * len(table) and np.abs(env[:, 2]).max() < 0.0045  # plane fit
    empty, _, why = split_object_environment(np.vstack([table, arm]), SplitConfig())
    assert len(empty) == 0 and "stands on the table" in why
    none, _, why = split_object_environment(cube, SplitConfig())
    assert len(none) == 0 and ("no table" in why or "points in the workspace" in why)


def test_baseline_grasp_closes_across_the_shortest_side_at_the_centre():
    R = np.eye(3)
    poses = baseline_grasps(np.array([0.5, 0.0, 0.03]), R, np.array([0.12, 0.06, 0.03]))
    assert poses.shape == (8, 4, 4)
    np.testing.assert_allclose(poses[:, :3, 3], np.tile([0.5, 0.0, 0.03], (8, 1)))
    assert np.allclose(np.abs(poses[:, :3, 1] @ R[:, 2]), 1.0)  # closing axis = shortest side
    assert all(np.allclose(np.linalg.det(T[:3, :3]), 1.0) for T in poses)


def _row(i: int, method: str, obj: str, ok: bool, rise: float = np.nan,
         outcome: str | None = None, reason: str = "") -> TrialRow:
    return TrialRow(i, method, obj, 0, outcome or ("success" if ok else "dropped"), reason, ok,
                    rise, 100.0 + i, 2.0, 10.0)


def test_report_rates_intervals_and_audit():
    rows = [_row(0, "expert", "mug", True, 0.15), _row(1, "expert", "mug", False, 0.0),
            _row(2, "expert", "cup", True, 0.02),  # held per gripper, not per ground truth
            _row(3, "baseline", "mug", False, np.nan, "plan_failed",
                 "planner: no collision-free grasp on any box (t = 5e-05)"),
            _row(4, "baseline", "cup", True, 0.15)]
    s = summarize(rows)
    e, b = s["methods"]["expert"], s["methods"]["baseline"]
    assert (e["successes"], e["n"]) == (2, 3) and e["rate"] == pytest.approx(2 / 3)
    assert e["per_object"]["mug"] == {"successes": 1, "n": 2, "rate": 0.5,
                                      "wilson95": wilson_interval(1, 2)}
    assert e["audit_agreement"] == pytest.approx(2 / 3) and e["n_audited"] == 3
    assert b["plan_failures"] == {"planner: no collision-free grasp on any box": 1}
    assert b["n_audited"] == 1 and b["audit_agreement"] == 1.0
    assert s["trials_per_wall_s"] == pytest.approx(0.5)
    lo, hi = wilson_interval(91, 105)  # the paper's 86.7%
    assert lo == pytest.approx(0.790, abs=2e-3) and hi == pytest.approx(0.918, abs=2e-3)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_trials_a_fault_ended_are_counted_apart_not_as_failures_of_a_method():
    rows = [_row(0, "expert", "mug", True, 0.15), _row(1, "expert", "mug", False, 0.0),
            _row(2, "expert", "mug", False, np.nan, "fault",
                 "move to the grasp: its server is gone (for 3.0 wall s)")]
    s = summarize(rows)
    assert s["faults"] == 1
    assert (s["methods"]["expert"]["successes"], s["methods"]["expert"]["n"]) == (1, 2)
    assert "fault" not in s["methods"]["expert"]["outcomes"]


def _paired_rows(a_wins: int, b_wins: int, both: int, neither: int) -> list[TrialRow]:
    """Placements of 'tape' and 'cup' (index = placement) with the given concordance."""
    rows, k = [], 0
    for ok_a, ok_b, n in ((True, False, a_wins), (False, True, b_wins), (True, True, both),
                          (False, False, neither)):
        for _ in range(n):
            obj = "tape" if k % 2 else "cup"
            rows += [replace(_row(2 * k, "expert", obj, ok_a), placement=k),
                     replace(_row(2 * k + 1, "centered", obj, ok_b), placement=k)]
            k += 1
    return rows


def test_paired_comparison_counts_discordant_placements_and_tests_them_exactly():
    rows = _paired_rows(a_wins=9, b_wins=1, both=20, neither=10)
    c = paired_comparison(rows, "expert", "centered")
    assert (c["n_pairs"], c["a_only"], c["b_only"]) == (40, 9, 1)
    assert c["difference"] == pytest.approx(8 / 40)
    # McNemar exact: two-sided binomial of 9 of 10 discordant pairs, 22/1024
    assert c["mcnemar_p"] == pytest.approx(22 / 1024)
    lo, hi = c["bootstrap95"]
    assert 0.0 < lo < 8 / 40 < hi < 0.45
    # no discordant pair: p = 1, and no placement in common: no comparison
    same = paired_comparison(_paired_rows(0, 0, 5, 5), "expert", "centered")
    assert same["mcnemar_p"] == 1.0 and same["bootstrap95"] == (0.0, 0.0)
    assert paired_comparison(rows, "expert", "geometric") is None


def test_summary_pairs_every_method_with_the_expert_and_rates_the_spannable_objects():
    rows = _paired_rows(a_wins=3, b_wins=0, both=2, neither=1)
    s = summarize(rows)
    assert [(c["a"], c["b"]) for c in s["paired"]] == [("expert", "centered")]
    panda = s["methods"]["expert"]["spannable"]["panda"]
    # the tape roll (89 mm) is beyond the Panda's stroke: only the cup placements count
    cups = [r for r in rows if r.method == "expert" and r.object_name == "cup"]
    assert panda["n"] == len(cups) and panda["successes"] == sum(r.success for r in cups)
    assert "tape" in BEYOND_STROKE["panda"] and "tape" not in BEYOND_STROKE["panda_wide"]
    assert s["methods"]["expert"]["spannable"]["panda_wide"]["n"] == 6
