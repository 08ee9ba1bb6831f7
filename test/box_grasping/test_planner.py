"""Algorithms 1 and 3 as a pure function: clouds + feasibility callback -> grasp or reason."""

import numpy as np
import pytest

from box_grasping.mvbb import MIN_EXTENT_M, SplitRule, fit_box
from box_grasping.planner import (
    CandidateRule,
    PlannerConfig,
    baseline_center_grasps,
    plan_grasp,
    plan_grasp_steps,
)
from regrasp_cell.geometry import HandModel, count_points_in_hand


def box_on_table(rng, ext=(0.05, 0.04, 0.12), n=3000, yaw=0.6):
    ext = np.asarray(ext)
    areas = np.repeat([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]], 2)
    face = rng.choice(6, n, p=areas / areas.sum())
    p = rng.uniform(-0.5, 0.5, (n, 3)) * ext
    axis = face // 2
    p[np.arange(n), axis] = np.where(face % 2 == 0, -0.5, 0.5) * ext[axis]
    p = p[p[:, 2] > -ext[2] / 2 + 1e-9]  # the table hides the bottom face
    c, s = np.cos(yaw), np.sin(yaw)
    p = p @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [0.5, 0.1, ext[2] / 2]
    g = np.linspace(-0.3, 0.3, 121)
    tx, ty = np.meshgrid(g + 0.5, g + 0.1)
    table = np.c_[tx.ravel(), ty.ravel(), np.full(tx.size, -0.001)]
    return p, table


def test_feasible_grasp_on_a_box():
    rng = np.random.default_rng(0)
    obj, table = box_on_table(rng)
    r = plan_grasp(obj, table)
    assert r.ok and r.reason == "" and r.chosen is not None
    cfg = PlannerConfig()
    T = r.chosen.T_world_hand
    assert count_points_in_hand(obj, T, cfg.hand)[0] <= cfg.max_object_hits
    assert count_points_in_hand(table, T, cfg.hand)[0] <= cfg.max_env_hits
    assert len(r.boxes) == 1
    box = r.boxes[0]
    # thumb along the longest side (the 120 mm vertical edge): jaws close across the box
    assert abs(T[:3, 0] @ box.R[:, 0]) == pytest.approx(1.0, abs=1e-6)
    span = np.abs(T[:3, 1] @ box.R) @ box.extent
    assert span <= HandModel.panda().max_opening_m
    assert r.t_used == 5e-5 and r.ranked[0] is r.chosen
    assert all(g.kin_feasible for g in r.ranked)


def test_callback_is_used_and_reason_when_it_rejects_all():
    rng = np.random.default_rng(1)
    obj, table = box_on_table(rng)
    seen = []

    def reject_all(poses):
        seen.append(poses.shape)
        return np.zeros(len(poses), dtype=bool)

    r = plan_grasp(obj, table, reject_all)
    assert not r.ok and r.chosen is None
    assert "none kinematically feasible" in r.reason
    ts = {a["t"] for a in r.attempts}
    assert ts == {5e-5, 2.5e-5, 1e-4}  # the paper's recovery: other values of t
    assert all(s[1:] == (4, 4) for s in seen) and len(seen) == len(r.attempts)

    def only_from_above(poses):
        return poses[:, 2, 2] < -0.99  # approach axis pointing down

    r2 = plan_grasp(obj, table, only_from_above)
    assert r2.ok and r2.chosen.T_world_hand[2, 2] < -0.99
    first_true = [g.kin_feasible for g in r2.ranked].index(True)
    assert r2.ranked[first_true] is r2.chosen


def test_steps_ask_once_per_box_and_take_a_thrown_failure_as_the_reason():
    obj, table = box_on_table(np.random.default_rng(1))
    steps = plan_grasp_steps(obj, table)
    first = next(steps)
    assert first.ndim == 3 and first.shape[1:] == (4, 4)
    second = steps.send(np.zeros(len(first), dtype=bool))
    assert second.shape[1:] == (4, 4)
    with pytest.raises(StopIteration) as done:
        steps.throw(RuntimeError("driver gone"))
    result = done.value.value
    assert not result.ok and "feasibility callback failed" in result.reason
    assert "driver gone" in result.reason and len(result.attempts) >= 2
    # accepting the second box's grasps gives plan_grasp's choice under the same answers
    steps = plan_grasp_steps(obj, table)
    next(steps)
    poses = steps.send(np.zeros(len(first), dtype=bool))
    with pytest.raises(StopIteration) as done:
        steps.send(np.ones(len(poses), dtype=bool))
    calls = []

    def second_box_only(p):
        calls.append(len(p))
        return np.full(len(p), len(calls) == 2)

    expected = plan_grasp(obj, table, second_box_only)
    assert done.value.value.ok and expected.ok
    np.testing.assert_array_equal(done.value.value.chosen.T_world_hand,
                                  expected.chosen.T_world_hand)
    without = plan_grasp_steps(obj, table, check_feasibility=False)
    with pytest.raises(StopIteration) as done:
        next(without)
    assert done.value.value.ok


def test_no_collision_free_grasp_on_a_wide_box():
    rng = np.random.default_rng(2)
    obj, table = box_on_table(rng, ext=(0.2, 0.15, 0.12))
    r = plan_grasp(obj, table)
    assert not r.ok and r.reason.startswith("no collision-free grasp")
    assert all(a["n_collision_free"] == 0 for a in r.attempts)


def test_bad_inputs_give_errors_or_reasons():
    rng = np.random.default_rng(3)
    obj, table = box_on_table(rng)
    r = plan_grasp(np.zeros((0, 3)), table)
    assert not r.ok and "object cloud has 0 finite points" in r.reason
    noisy = obj.copy()
    noisy[::10] = np.nan
    r = plan_grasp(noisy, table)
    assert r.ok and r.n_dropped_nonfinite == len(obj[::10])
    with pytest.raises(ValueError, match="object_points"):
        plan_grasp(np.zeros((10, 2)), table)
    r = plan_grasp(obj, table, lambda p: np.ones(3, bool))
    assert not r.ok and "shape" in r.reason

    def broken(poses):
        raise RuntimeError("service down")

    r = plan_grasp(obj, table, broken)
    assert not r.ok and "service down" in r.reason
    planar = np.c_[rng.uniform(0, 0.05, (500, 2)), np.zeros(500)]
    r = plan_grasp(planar, None)
    assert r.ok and r.boxes[0].extent[2] == MIN_EXTENT_M and r.chosen.T_world_hand[2, 2] < -0.99
    with pytest.raises(ValueError, match="t must"):
        plan_grasp(obj, table, config=PlannerConfig(rule=SplitRule(t=-1)))


def test_huge_cloud_is_capped():
    rng = np.random.default_rng(4)
    obj, table = box_on_table(rng, n=3000)
    huge = np.repeat(obj, 70, axis=0) + rng.normal(0, 2e-4, (len(obj) * 70, 3))
    r = plan_grasp(huge, table)
    assert r.ok and r.boxes[0].n_points == PlannerConfig().max_object_points


def test_baseline_center_grasps():
    rng = np.random.default_rng(5)
    obj, _ = box_on_table(rng)
    box = fit_box(obj)
    poses = baseline_center_grasps(box)
    assert poses.shape == (8, 4, 4)
    np.testing.assert_allclose(poses[:, :3, 3], np.tile(box.center, (8, 1)))
    np.testing.assert_allclose(np.abs(poses[:, :3, 1] @ box.R[:, 2]), 1.0)
    assert poses[0, 2, 2] == pytest.approx(min(p[2, 2] for p in poses))
    np.testing.assert_allclose(np.linalg.det(poses[:, :3, :3]), 1.0)


def test_pose7_and_box_quaternion():
    from scipy.spatial.transform import Rotation

    from box_grasping.planner import pose7_from_matrix

    R = Rotation.from_euler("xyz", [0.1, 0.2, 0.3])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R.as_matrix(), [1, 2, 3]
    p = pose7_from_matrix(T)
    np.testing.assert_allclose(p[:3], [1, 2, 3])
    q = R.as_quat()
    assert abs(p[3:] @ q) == pytest.approx(1.0)
    assert pose7_from_matrix(np.stack([T, T])).shape == (2, 7)
    box = fit_box(np.random.default_rng(6).uniform(-1, 1, (200, 3)) * [0.05, 0.03, 0.01])
    np.testing.assert_allclose(Rotation.from_quat(box.quaternion_xyzw).as_matrix(), box.R,
                               atol=1e-12)


def test_box_center_rule_checks_the_baseline_grasps_like_algorithm_3():
    rng = np.random.default_rng(6)
    cfg = PlannerConfig(candidates=CandidateRule.BOX_CENTER)
    # a standing stick: from above the palm would sit in its top, from the side it is free
    obj, table = box_on_table(rng, ext=(0.03, 0.02, 0.2), yaw=0.3)
    r = plan_grasp(obj, table, config=cfg)
    assert r.ok and (r.chosen.face, r.chosen.side) == ("center", "shortest")
    centre = baseline_center_grasps(r.boxes[r.chosen.box_rank])
    assert min(np.abs(T - r.chosen.T_world_hand).max() for T in centre) < 1e-9
    assert abs(r.chosen.T_world_hand[2, 2]) < 1e-6  # approached from the side ...
    assert r.attempts[0]["n_candidates"] == 8
    assert r.attempts[0]["n_object_collision"] >= 2  # ... as the two from above collide
    hand = cfg.hand
    assert count_points_in_hand(obj, r.chosen.T_world_hand, hand)[0] <= cfg.max_object_hits
    # the unchecked baseline's first pose (straight down) is the one the check rejected
    assert centre[0][2, 2] < -0.99
    assert count_points_in_hand(obj, centre[0], hand)[0] > cfg.max_object_hits
    # a box wider than the jaw in every direction has no centre grasp either
    wide, table = box_on_table(rng, ext=(0.2, 0.15, 0.12))
    r = plan_grasp(wide, table, config=cfg)
    assert not r.ok and r.reason.startswith("no collision-free grasp")
    with pytest.raises(ValueError):
        PlannerConfig(candidates="nearest").validate()
