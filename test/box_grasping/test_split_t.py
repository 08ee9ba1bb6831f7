"""Automatic choice of t per cloud (split_t.py, PlannerConfig.t_mode): the description length
prefers the decomposition whose box faces meet the points, the planner plans on it, falls back to
the next candidate without a feasible grasp, and the fixed mode is untouched."""

import dataclasses

import numpy as np
import pytest

from box_grasping.mvbb import Box, SplitRule, decompose, decompose_leaves
from box_grasping.planner import PlannerConfig, plan_grasp, t_choice_note
from box_grasping.split_t import (
    BOX_PARAMETERS,
    SplitTMode,
    description_length,
    face_residuals,
    rank_t_candidates,
)

COARSE, FINE = 2e-4, 5e-5  # m^3: the L's smaller bar (1.28e-4 m^3) lies between them
NOISE = PlannerConfig().t_noise_m


def _bar_surface(rng, lo, hi, n):
    """n points uniform on the surface of the axis-aligned box [lo, hi] (m)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ext = hi - lo
    areas = np.repeat([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]], 2)
    face = rng.choice(6, n, p=areas / areas.sum())
    p = lo + rng.uniform(0, 1, (n, 3)) * ext
    axis = face // 2
    p[np.arange(n), axis] = np.where(face % 2 == 0, lo[axis], hi[axis])
    return p


def l_shape(rng, n=4000):
    """A standing L bracket (m): a 120 x 40 x 40 mm foot and a 40 x 40 x 80 mm post on it, the
    outer surface only (the face they share is inside), seen above a table grid."""
    foot = ([0.44, 0.08, 0.0], [0.56, 0.12, 0.04])
    post = ([0.44, 0.08, 0.04], [0.48, 0.12, 0.12])
    pts = np.concatenate([_bar_surface(rng, *foot, n // 2), _bar_surface(rng, *post, n // 2)])
    shared = (np.abs(pts[:, 2] - 0.04) < 1e-12) & (pts[:, 0] <= 0.48)
    pts = pts[~shared & (pts[:, 2] > 1e-9)]  # the table hides the bottom face
    g = np.linspace(-0.3, 0.3, 121)
    tx, ty = np.meshgrid(g + 0.5, g + 0.1)
    table = np.c_[tx.ravel(), ty.ravel(), np.full(tx.size, -0.001)]
    return pts, table


def upright_box(rng, n=3000):
    pts = _bar_surface(rng, [0.475, 0.08, 0.0], [0.525, 0.12, 0.12], n)
    return pts[pts[:, 2] > 1e-9]


def test_face_residual_and_description_length_by_hand() -> None:
    box = Box(np.zeros(3), np.eye(3), np.array([0.04, 0.04, 0.04]), 3)
    pts = np.array([[0.02, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.015, 0.0], [0.1, 0.0, 0.0]])
    np.testing.assert_allclose(face_residuals(box, pts), [0.0, 0.02, 0.005, 0.0], atol=1e-15)
    dl, rms = description_length([(box, pts[:3])], noise_m=0.002)
    mean_sq = (0.02**2 + 0.005**2) / 3
    assert rms == pytest.approx(np.sqrt(mean_sq))
    assert dl == pytest.approx(1.5 * np.log(mean_sq + 0.002**2) + 0.5 * BOX_PARAMETERS * np.log(3))


def test_the_l_shape_is_described_better_by_its_two_bars() -> None:
    obj, _ = l_shape(np.random.default_rng(0))
    rule = SplitRule()
    assert len(decompose(obj, rule=dataclasses.replace(rule, t=COARSE))) == 1
    fine = decompose(obj, rule=dataclasses.replace(rule, t=FINE))
    assert len(fine) == 2
    np.testing.assert_allclose(sorted(b.volume for b in fine), [1.28e-4, 1.92e-4], rtol=0.02)
    ranked = rank_t_candidates(obj, (COARSE, FINE), rule=rule, max_boxes=16, noise_m=NOISE)
    assert [s.t for s in ranked] == [FINE, COARSE]  # listed second, chosen first
    best, worse = ranked
    assert len(best.boxes) == 2 and len(worse.boxes) == 1
    assert best.residual_rms_m < 0.1 * NOISE  # the bars' faces are the surface
    assert worse.residual_rms_m > 2 * NOISE  # the inner faces lie off the bounding box
    assert best.description_length < worse.description_length


def test_a_box_keeps_the_coarse_t_and_ties_keep_the_configured_order() -> None:
    obj = upright_box(np.random.default_rng(1))
    rule = SplitRule()
    for candidates in ((COARSE, 1e-5), (1e-5, COARSE)):
        ranked = rank_t_candidates(obj, candidates, rule=rule, max_boxes=16, noise_m=NOISE)
        assert all(len(s.boxes) == 1 for s in ranked)
        assert ranked[0].description_length == ranked[1].description_length
        assert [s.t for s in ranked] == list(candidates)
    # with a split forced anyway (no gain required), the extra box does not pay for itself
    free = SplitRule(t=0.0, min_rel_gain=0.0)
    leaves_one = decompose_leaves(obj, rule=free, max_boxes=1)
    leaves_many = decompose_leaves(obj, rule=free, max_boxes=4)
    assert len(leaves_one) == 1 and len(leaves_many) > 1
    assert description_length(leaves_one, NOISE)[0] < description_length(leaves_many, NOISE)[0]


def test_auto_mode_plans_on_the_chosen_decomposition() -> None:
    obj, table = l_shape(np.random.default_rng(2))
    auto = PlannerConfig(t_mode=SplitTMode.AUTO, t_candidates=(COARSE, FINE))
    r = plan_grasp(obj, table, config=auto)
    assert r.ok and r.t_used == FINE and len(r.boxes) == 2
    assert r.t_mode == SplitTMode.AUTO and [s.t for s in r.t_scores] == [FINE, COARSE]
    assert {a["t"] for a in r.attempts} == {FINE}  # the first candidate had a grasp
    fixed = plan_grasp(obj, table, config=PlannerConfig(rule=SplitRule(t=FINE), t_recovery=()))
    np.testing.assert_array_equal(r.chosen.T_world_hand, fixed.chosen.T_world_hand)
    again = plan_grasp(obj, table, config=auto)
    np.testing.assert_array_equal(again.chosen.T_world_hand, r.chosen.T_world_hand)
    assert [s.description_length for s in again.t_scores] == [
        s.description_length for s in r.t_scores]
    note = t_choice_note(r)
    assert note == (f"t = 5e-05 chosen automatically among 0.0002, 5e-05 by description length "
                    f"(rank 1 of 2, {r.t_scores[0].description_length:.0f} nats)")


def test_auto_mode_falls_back_to_the_next_candidate_without_a_feasible_grasp() -> None:
    obj, table = l_shape(np.random.default_rng(3))
    auto = PlannerConfig(t_mode=SplitTMode.AUTO, t_candidates=(COARSE, FINE))
    none = plan_grasp(obj, table, lambda p: np.zeros(len(p), dtype=bool), config=auto)
    assert not none.ok and "t = 5e-05, 0.0002 by increasing description length" in none.reason
    n_fine = sum(1 for a in none.attempts if a["t"] == FINE and a["n_collision_free"] > 0)
    assert n_fine >= 1
    calls = []

    def reject_the_fine_boxes(poses):
        calls.append(len(poses))
        return np.full(len(poses), len(calls) > n_fine)

    r = plan_grasp(obj, table, reject_the_fine_boxes, config=auto)
    assert r.ok and r.t_used == COARSE and len(r.boxes) == 1
    assert t_choice_note(r).startswith("t = 0.0002 chosen automatically among 0.0002, 5e-05")
    assert "(rank 2 of 2," in t_choice_note(r)


def test_the_fixed_mode_ignores_the_auto_parameters() -> None:
    obj, table = l_shape(np.random.default_rng(4))
    ref = plan_grasp(obj, table)
    other = plan_grasp(obj, table, config=PlannerConfig(t_candidates=(3e-5,), t_noise_m=0.05))
    assert ref.t_mode == SplitTMode.FIXED and ref.t_scores == [] and t_choice_note(ref) == ""
    assert ref.t_used == other.t_used == PlannerConfig().rule.t
    np.testing.assert_array_equal(ref.chosen.T_world_hand, other.chosen.T_world_hand)
    assert [b.volume for b in ref.boxes] == [b.volume for b in other.boxes]
    assert ref.attempts == other.attempts


@pytest.mark.parametrize(("changes", "name"), [
    ({"t_mode": "sometimes"}, "t_mode"),
    ({"t_mode": SplitTMode.AUTO, "t_candidates": ()}, "t_candidates"),
    ({"t_candidates": (1e-5, 1e-5)}, "t_candidates must be distinct"),
    ({"t_candidates": (1e-5, float("nan"))}, "t_candidates"),
    ({"t_noise_m": 0.0}, "t_noise_m"),
    ({"t_noise_m": float("inf")}, "t_noise_m"),
])
def test_bad_auto_values_are_refused_by_name(changes: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        PlannerConfig(**changes).validate()
