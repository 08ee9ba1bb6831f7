"""Q_v and the Miller-Allen grasp wrench space on hand-computed cases and an LP reference."""

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from haptic_explore.wrench_space import (
    active_contacts,
    contact_wrenches,
    force_wrench_space_volume,
    friction_cone_edges,
    grasp_wrench_space,
)


def test_balanced_four_finger_is_regular_tetrahedron():
    # alternate cube corners: cube of side 2 (volume 8) minus 4 corner tetrahedra of 4/3 each
    f = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    q = force_wrench_space_volume(f)
    assert q == pytest.approx(8.0 - 4 * 4.0 / 3.0, rel=1e-12)
    # origin inside: the tips-only hull agrees
    assert q == pytest.approx(ConvexHull(f).volume, rel=1e-12)
    assert force_wrench_space_volume(3.0 * f) == pytest.approx(27.0 * q, rel=1e-12)


def test_four_coplanar_tips_give_square_pyramid():
    a, c = 2.0, 5.0
    f = np.array([[a, a, c], [a, -a, c], [-a, a, c], [-a, -a, c]])
    # square base (2a)^2 at height c, apex at the origin
    assert force_wrench_space_volume(f) == pytest.approx((2 * a) ** 2 * c / 3.0, rel=1e-12)


def test_three_contacts_give_tetrahedron_with_origin():
    f = np.array([[2.0, 0, 0], [0, 3.0, 0], [0, 0, 4.0]])
    assert force_wrench_space_volume(f) == pytest.approx(2 * 3 * 4 / 6.0, rel=1e-12)
    rng = np.random.default_rng(3)
    for _ in range(20):
        f = rng.normal(size=(3, 3))
        assert force_wrench_space_volume(f) == pytest.approx(abs(np.linalg.det(f)) / 6.0,
                                                             rel=1e-9)


def test_fewer_than_three_or_flat_contacts_give_zero():
    assert force_wrench_space_volume(np.array([[1.0, 0, 0], [0, 1.0, 0]])) == 0.0
    assert force_wrench_space_volume(np.zeros((0, 3))) == 0.0
    # three forces in one plane through the origin: flat hull
    assert force_wrench_space_volume(np.array([[1.0, 0, 0], [0, 1, 0], [1, 1, 0]])) == 0.0
    # inactive (zero-force) contacts do not count
    f = np.array([[2.0, 0, 0], [0, 3.0, 0], [0, 0, 0], [0, 0, 0]])
    assert force_wrench_space_volume(f) == 0.0
    assert active_contacts(f).tolist() == [True, True, False, False]
    f[2] = [0, 0, 4.0]
    assert force_wrench_space_volume(f) == pytest.approx(4.0, rel=1e-12)


def test_bad_force_input_is_rejected():
    with pytest.raises(ValueError, match="forces"):
        force_wrench_space_volume(np.ones((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        force_wrench_space_volume(np.array([[np.nan, 0, 0], [0, 1, 0], [0, 0, 1]]))


def test_friction_cone_edges_have_the_cone_angle():
    n = np.array([0.3, -0.5, 0.8])
    e = friction_cone_edges(n, 0.4, 8)
    n = n / np.linalg.norm(n)
    assert e.shape == (8, 3)
    np.testing.assert_allclose(e @ n, 1.0, atol=1e-12)
    tang = e - np.outer(e @ n, n)
    np.testing.assert_allclose(np.linalg.norm(tang, axis=1), 0.4, atol=1e-12)
    np.testing.assert_allclose(tang.sum(axis=0), 0.0, atol=1e-12)


def _lp_strictly_inside(W):
    """Independent force-closure test: the origin is interior to conv(W) iff W spans R^6 and
    some strictly positive combination of the wrenches is zero (max s: lambda_i >= s)."""
    if np.linalg.matrix_rank(W) < 6:
        return False
    m = W.shape[0]
    c = np.zeros(m + 1)
    c[-1] = -1.0
    A_eq = np.vstack([np.hstack([W.T, np.zeros((6, 1))]), np.hstack([np.ones(m), [0.0]])])
    b_eq = np.concatenate([np.zeros(6), [1.0]])
    A_ub = np.hstack([-np.eye(m), np.ones((m, 1))])
    res = linprog(c, A_ub=A_ub, b_ub=np.zeros(m), A_eq=A_eq, b_eq=b_eq,
                  bounds=[(0, None)] * m + [(None, None)], method="highs")
    return res.status == 0 and -res.fun > 1e-9


def _cube_grasp():
    h = 0.03
    P = np.array([[h, 0, 0.01], [-h, 0, -0.01], [0, h, 0.0], [0, -h, 0.0]])
    N = np.array([[-1.0, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0]])
    return P, N


def test_force_closure_grasp_has_positive_epsilon():
    P, N = _cube_grasp()
    g = grasp_wrench_space(P, N, mu=0.5, n_edges=8)
    W, r = contact_wrenches(P, N, mu=0.5, n_edges=8)
    assert g.force_closure and g.epsilon > 0.01 and g.volume > 0
    assert _lp_strictly_inside(W)
    assert r == pytest.approx(np.linalg.norm(P - P.mean(axis=0), axis=1).max())
    # epsilon is the radius of the largest origin-centred ball inside the hull: every support
    # value max_i <u, w_i> is at least epsilon, and the nearest facet attains it
    rng = np.random.default_rng(0)
    u = rng.normal(size=(20000, 6))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    support = (u @ W.T).max(axis=1)
    assert support.min() >= g.epsilon - 1e-12
    hull = ConvexHull(W)
    k = np.argmin(-hull.equations[:, -1])
    assert (W @ hull.equations[k, :6]).max() == pytest.approx(g.epsilon, rel=1e-9)
    # more friction can only enlarge the wrench space
    g2 = grasp_wrench_space(P, N, mu=0.8, n_edges=8)
    assert g2.epsilon > g.epsilon and g2.volume > g.volume


def test_non_closure_grasps_have_zero_epsilon():
    # two antipodal point contacts cannot resist torque about the line joining them
    P = np.array([[0.03, 0, 0], [-0.03, 0, 0]])
    N = np.array([[-1.0, 0, 0], [1, 0, 0]])
    g = grasp_wrench_space(P, N, mu=0.5)
    assert (g.epsilon, g.force_closure) == (0.0, False)
    assert not _lp_strictly_inside(contact_wrenches(P, N, mu=0.5)[0])
    # four contacts all pushing from one side: the hull does not contain the origin
    P = np.array([[0.03, 0.01, 0.01], [0.03, -0.01, 0.01], [0.03, 0.0, -0.01], [0.03, 0, 0.0]])
    N = np.tile([-1.0, 0, 0], (4, 1))
    g = grasp_wrench_space(P, N, mu=0.5)
    W = contact_wrenches(P, N, mu=0.5)[0]
    assert (g.epsilon, g.force_closure) == (0.0, False)
    assert not _lp_strictly_inside(W)
    # frictionless fingertips on the cube grasp: 4 contacts are far from enough
    P, N = _cube_grasp()
    g = grasp_wrench_space(P, N, mu=0.0)
    assert not g.force_closure and g.epsilon == 0.0


def test_lp_and_epsilon_agree_on_random_grasps():
    rng = np.random.default_rng(7)
    outcomes = set()
    for _ in range(12):
        d = rng.normal(size=(4, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        P = 0.04 * d
        N = -d + 0.3 * rng.normal(size=(4, 3))
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        g = grasp_wrench_space(P, N, mu=0.4)
        W = contact_wrenches(P, N, mu=0.4)[0]
        assert g.force_closure == _lp_strictly_inside(W)
        assert g.force_closure == (g.epsilon > 0)
        outcomes.add(g.force_closure)
    assert outcomes == {True, False}
