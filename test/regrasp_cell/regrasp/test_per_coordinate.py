"""Per-coordinate bandwidths of the KDE Bayes classifier (an extension of III.B)."""

import math

import numpy as np
import pytest
from scipy import stats

from regrasp_cell.regrasp import RHO_MM, KDEBayesClassifier, load_model, save_model
from regrasp_cell.regrasp.kernels import action_group, per_coordinate, state_group
from regrasp_cell.regrasp.models import choose_per_coordinate
from regrasp_cell.regrasp.synthetic import make_regrasp_data


def _wide_x(n, seed):
    """The synthetic regrasp problem with the cube's x spread over 80 mm, as in the cell's
    in-hand states: P(grasped) depends on y, theta and d only."""
    d = make_regrasp_data(n, seed=seed)
    d.s[:, 0] = np.random.default_rng(seed + 100).uniform(-30.0, 50.0, n)
    return d


def test_groups_keep_the_paper_kernels_one_coordinate_each():
    groups = per_coordinate([state_group(), action_group()])
    assert [g.name for g in groups] == ["state.x_mm", "state.y_mm", "state.theta_rad",
                                        "action.d_mm", "action.z_mm", "action.alpha_rad"]
    assert [g.coords[0].kind for g in groups] == ["linear"] * 2 + ["angular"] + ["linear"] * 3
    assert groups[2].coords[0].scale == groups[5].coords[0].scale == pytest.approx(RHO_MM)


def test_fixed_bandwidths_match_the_product_kernel_by_hand():
    d = make_regrasp_data(40, seed=3)
    h = np.array([[2.0, 3.0, 4.0, 5.0, 6.0, 7.0], [3.0, 2.5, 6.0, 4.0, 8.0, 9.0]])
    m = KDEBayesClassifier(per_coordinate=True, bandwidth=h).fit(d.s, d.a, d.grasped)

    def dens(k, s, a):
        S, A = d.s[d.grasped == bool(k)], d.a[d.grasped == bool(k)]
        hx, hy, ht, hd, hz, ha = h[k]
        kappa = RHO_MM**2 / ht**2
        return np.mean(stats.norm.pdf(s[0], S[:, 0], hx) * stats.norm.pdf(s[1], S[:, 1], hy)
                       * stats.vonmises.pdf(s[2], kappa, loc=S[:, 2])
                       * stats.norm.pdf(a[0], A[:, 0], hd) * stats.norm.pdf(a[1], A[:, 1], hz)
                       * stats.norm.pdf(a[2], A[:, 2], ha / RHO_MM))

    q = make_regrasp_data(4, seed=4)
    logd = m.class_log_density(q.s, q.a)
    for i in range(4):
        np.testing.assert_allclose(np.exp(logd[i]), [dens(0, q.s[i], q.a[i]),
                                                     dens(1, q.s[i], q.a[i])], rtol=1e-9)


def test_posterior_search_widens_the_coordinates_the_outcome_ignores():
    d = _wide_x(600, seed=21)
    tied = KDEBayesClassifier(criterion="posterior").fit(d.s, d.a, d.grasped)
    free = KDEBayesClassifier(criterion="posterior", per_coordinate=True).fit(
        d.s, d.a, d.grasped)
    assert free.bandwidth_.shape == (2, 6) and free.converged_.all()
    h = free.bandwidth_
    # x (column 0) carries no information: its kernel ends far wider than y's (column 1)
    assert np.all(h[:, 0] > 4.0 * h[:, 1])
    fresh = _wide_x(2000, seed=22)
    err_tied = np.mean(np.abs(tied.predict_proba(fresh.s, fresh.a) - fresh.p_true))
    err_free = np.mean(np.abs(free.predict_proba(fresh.s, fresh.a) - fresh.p_true))
    assert err_free < 0.8 * err_tied


def test_option_checks_and_round_trip(tmp_path):
    with pytest.raises(ValueError, match="per_coordinate"):
        KDEBayesClassifier(per_coordinate=True, plain_gaussian=True)
    d = make_regrasp_data(150, seed=6)
    m = KDEBayesClassifier(per_coordinate=True).fit(d.s, d.a, d.grasped)
    save_model(m, tmp_path / "clf")
    m2 = load_model(tmp_path / "clf")
    assert m2.per_coordinate and not m2.plain_gaussian
    np.testing.assert_allclose(m2.predict_proba(d.s, d.a), m.predict_proba(d.s, d.a))
    assert math.isfinite(float(m2.cv_nll_.sum()))


def test_cross_validation_decides_below_the_class_size():
    d = _wide_x(400, seed=23)
    # enough trials in both classes: per coordinate without asking
    assert choose_per_coordinate(d.s, d.a, d.grasped, min_class_trials=0, seed=0,
                                 criterion="posterior")
    # fewer: cross-validation, which prefers them where x carries no information
    assert choose_per_coordinate(d.s, d.a, d.grasped, min_class_trials=10_000, seed=0,
                                 criterion="posterior")
    # a class too small to leave a fold out of: h1, h2
    y = np.zeros(40, dtype=bool)
    y[:2] = True
    assert not choose_per_coordinate(d.s[:40], d.a[:40], y, min_class_trials=10_000, seed=0,
                                     criterion="posterior")
