"""SE(3) kernel density: normalization, evaluation against scipy, sampling vs evaluation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate, stats
from scipy.spatial.transform import Rotation
from scipy.special import i1

from grasp_density import quaternion as quat
from grasp_density import se3_density as sd
from grasp_density.errors import NotFittedError
from grasp_density.se3_density import SE3Density


def _quad_s3_half(kappa: float) -> float:
    """Integral over S^3 of exp(kappa (cos phi - 1)), area element 4 pi sin^2 phi dphi."""
    f = lambda phi: math.exp(kappa * (math.cos(phi) - 1.0)) * 4.0 * math.pi * math.sin(phi) ** 2  # noqa: E731
    brk = min(math.pi, 40.0 / math.sqrt(kappa))
    a, _ = integrate.quad(f, 0.0, brk, epsabs=0, epsrel=1e-12, limit=200)
    if brk >= math.pi:
        return a
    b, _ = integrate.quad(f, brk, math.pi, epsabs=0, epsrel=1e-12, limit=200)
    return a + b


@pytest.mark.parametrize("kappa", [0.3, 4.0, 52.5, 525.0, 2.0e4])
def test_vmf_normalizer_matches_numerical_integration(kappa: float) -> None:
    # C_4 e^kappa * integral of exp(kappa (cos - 1)) must be 1
    total = math.exp(float(sd.log_vmf_normalizer_s3(kappa)) + kappa) * _quad_s3_half(kappa)
    assert total == pytest.approx(1.0, rel=1e-9)
    if kappa < 500:  # I_1 overflows nowhere here; direct formula as a second reference
        assert math.exp(float(sd.log_vmf_normalizer_s3(kappa))) == pytest.approx(
            kappa / (4 * math.pi**2 * i1(kappa)), rel=1e-12
        )


def test_sigma_r_maps_to_kappa_as_rotation_vector_std() -> None:
    kappa = sd.kappa_from_sigma_r(math.radians(5.0))
    assert kappa == pytest.approx(4.0 / math.radians(5.0) ** 2)
    rng = np.random.default_rng(1)
    q = sd.sample_vmf_s3(np.tile([0.0, 0.0, 0.0, 1.0], (40000, 1)), kappa, rng)
    rotvec = Rotation.from_quat(q).as_rotvec()
    std = rotvec.std(axis=0)
    np.testing.assert_allclose(std, math.radians(5.0), rtol=0.03)


def test_kernel_integrates_to_one_monte_carlo_small_kappa() -> None:
    """Grid (trapezoid) in position x uniform quaternions (Monte Carlo) on S^3."""
    rng = np.random.default_rng(2)
    sigma_t = 10.0
    mu_q = quat.uniform(1, rng)
    d = SE3Density(sigma_t_mm=sigma_t, sigma_r_rad=1.2, method="dense").fit(
        [[3.0, -2.0, 5.0]], mu_q
    )
    h = 1.0 * sigma_t  # trapezoid error on a Gaussian at this spacing ~ exp(-2 pi^2)
    axis = np.arange(-7 * sigma_t, 7 * sigma_t + 1e-9, h)
    g = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    g += np.array([3.0, -2.0, 5.0])
    k = 128
    pos = np.repeat(g, k, axis=0)
    q = quat.uniform(pos.shape[0], rng)
    vals = d.evaluate(pos, q).reshape(-1, k) * (h**3) * (2 * math.pi**2)
    per_cell = vals.mean(axis=1)
    estimate = per_cell.sum()
    se = math.sqrt(np.sum(vals.var(axis=1, ddof=1) / k))
    assert abs(estimate - 1.0) < 4 * se + 1e-6
    assert se < 0.01  # the test has power: 1 % resolution


def test_kernel_integrates_to_one_quadrature_default_bandwidths() -> None:
    """Default 10 mm / 5 deg kernel: 2-D Gauss-Legendre in (radius, angle) of evaluate()."""
    rng = np.random.default_rng(3)
    mu_t = np.array([[10.0, 20.0, 30.0]])
    mu_q = quat.uniform(1, rng)
    d = SE3Density(method="dense").fit(mu_t, mu_q)
    x, wx = np.polynomial.legendre.leggauss(80)
    r = 0.5 * (x + 1) * 80.0  # 0 .. 8 sigma_t
    wr = 0.5 * 80.0 * wx
    phi_max = 0.8  # rad on S^3, exp(-kappa (1 - cos)) < e^-150 beyond
    phi = 0.5 * (x + 1) * phi_max
    wphi = 0.5 * phi_max * wx
    direction = np.array([0.6, 0.0, 0.8])
    nu = np.array([0.0, 1.0, 0.0, 0.0]) - mu_q[0] * mu_q[0, 1]
    nu /= np.linalg.norm(nu)
    R, PHI = np.meshgrid(r, phi, indexing="ij")
    pos = mu_t + R.reshape(-1, 1) * direction
    q = np.cos(PHI.reshape(-1, 1)) * mu_q + np.sin(PHI.reshape(-1, 1)) * nu
    vals = d.evaluate(pos, q).reshape(R.shape)
    jac = (4 * math.pi * r**2)[:, None] * (4 * math.pi * np.sin(phi) ** 2)[None, :]
    # the antipodal half near -mu carries the same mass again: factor 2
    total = 2.0 * np.sum(vals * jac * wr[:, None] * wphi[None, :])
    assert total == pytest.approx(1.0, rel=1e-6)


def _scipy_reference(d: SE3Density, x: np.ndarray, q: np.ndarray) -> np.ndarray:
    out = np.zeros(x.shape[0])
    cov = d.sigma_t_mm**2 * np.eye(3)
    for mu_t, mu_q, w in zip(d.positions_, d.quaternions_, d.weights_, strict=True):
        vmf = stats.vonmises_fisher(mu_q, d.kappa_)
        rot = 0.5 * (vmf.pdf(q) + vmf.pdf(-q))
        out += w * stats.multivariate_normal(mu_t, cov).pdf(x) * rot
    return out


@pytest.mark.parametrize("sigma_r_deg", [5.0, 25.0])
def test_evaluate_matches_scipy_reference(sigma_r_deg: float) -> None:
    rng = np.random.default_rng(4)
    n = 40
    p = rng.normal(scale=15.0, size=(n, 3))
    q = quat.uniform(n, rng)
    w = rng.uniform(0.1, 1.0, n)
    d = SE3Density(sigma_r_rad=math.radians(sigma_r_deg), method="dense").fit(p, q, w)
    xs, qs = d.sample(300, rng=rng)
    xs[:50] = rng.normal(scale=40.0, size=(50, 3))
    qs[:50] = quat.uniform(50, rng)
    qs /= np.linalg.norm(qs, axis=1, keepdims=True)  # samples are unit to float32 precision
    ref = _scipy_reference(d, xs, qs)
    dense = d.evaluate(xs, qs)
    np.testing.assert_allclose(dense, ref, rtol=1e-9, atol=1e-300)
    d.method = "tree"
    tree = d.evaluate(xs, qs)
    assert np.max(np.abs(tree - ref)) <= d.truncation_bound_


def test_tree_matches_dense_within_stated_bound() -> None:
    rng = np.random.default_rng(5)
    n = 1000
    p = rng.uniform(-80, 80, (n, 3))
    q = quat.uniform(n, rng)
    q[: n // 2] = q[0] + 0.05 * rng.normal(size=(n // 2, 4))  # a cluster of similar orientations
    q[n // 2 : n // 2 + 50, 3] = 1e-3  # quaternions near the w = 0 equator
    errors = {}
    for c in (2.0, 5.0):
        d = SE3Density(truncation_sigmas=c).fit(p, q)
        xs, qs = d.sample(3000, rng=rng)
        d.method = "dense"
        dense = d.evaluate(xs, qs)
        d.method = "tree"
        tree = d.evaluate(xs, qs)
        errors[c] = np.max(np.abs(tree - dense))
        assert errors[c] <= d.truncation_bound_
        assert np.all(tree <= dense * (1 + 1e-12) + 1e-300)  # truncation only removes mass
    # the comparison has power: a coarse cut-off gives a visible, larger error
    assert errors[2.0] > 100 * errors[5.0]


@pytest.mark.parametrize("sigma_r_rad", [math.radians(5.0), 1.2])
def test_tree_handles_orientations_around_the_hemisphere_boundary(sigma_r_rad: float) -> None:
    """Orientations on a great circle: many particles sit near any hemisphere's equator,
    where the antipodal half -mu of a kernel is as close to a query as +mu of another."""
    rng = np.random.default_rng(14)
    n = 400
    t = rng.uniform(0, math.pi, n)
    q = np.c_[np.cos(t), np.sin(t), np.zeros(n), np.zeros(n)]
    p = rng.normal(scale=5.0, size=(n, 3))
    d = SE3Density(sigma_r_rad=sigma_r_rad).fit(p, q)
    xs, qs = d.sample(2000, rng=rng)
    d.method = "tree"
    tree = d.evaluate(xs, qs)
    d.method = "dense"
    dense = d.evaluate(xs, qs)
    assert np.max(np.abs(tree - dense)) <= d.truncation_bound_
    assert np.median(dense) > 30 * d.truncation_bound_  # the bound is tight enough to matter
    owners = d._particle_embedding()[1]
    assert owners.size > 1.1 * n  # the case is exercised: many mirrored kernel halves


def test_sampled_angle_follows_analytic_marginal() -> None:
    """KS test of the half-angle psi = arccos|mu.q| against quadrature of its density."""
    rng = np.random.default_rng(6)
    for kappa in (3.0, 525.0):
        mu_q = quat.uniform(1, rng)
        d = SE3Density(sigma_r_rad=sd.sigma_r_from_kappa(kappa)).fit([[0.0, 0.0, 0.0]], mu_q)
        _, q = d.sample(20000, rng=rng)
        psi = np.arccos(np.clip(np.abs(q @ mu_q[0]), 0, 1))
        c4 = math.exp(float(sd.log_vmf_normalizer_s3(kappa)))
        dens = lambda t, k=kappa, c=c4: c * 4 * math.pi * math.sin(t) ** 2 * (  # noqa: E731
            math.exp(k * math.cos(t)) + math.exp(-k * math.cos(t))
        )
        grid = np.linspace(0, math.pi / 2, 4001)
        pdf = np.array([dens(t) for t in grid])
        cdf = integrate.cumulative_trapezoid(pdf, grid, initial=0.0)
        assert cdf[-1] == pytest.approx(1.0, rel=1e-4)
        result = stats.kstest(psi, lambda t, g=grid, c=cdf: np.interp(t, g, c / c[-1]))
        assert result.pvalue > 0.01
        # antipodal symmetry: half of the draws have a negative dot product with mu
        neg = int(np.sum(q @ mu_q[0] < 0))
        assert stats.binomtest(neg, q.shape[0], 0.5).pvalue > 0.01


def test_sampled_positions_mean_and_covariance() -> None:
    rng = np.random.default_rng(7)
    p = np.array([[0.0, 0.0, 0.0], [100.0, -50.0, 20.0], [-30.0, 60.0, 10.0]])
    w = np.array([0.5, 0.3, 0.2])
    d = SE3Density(sigma_t_mm=8.0).fit(p, quat.uniform(3, rng), w)
    for selection in ("alias", "systematic"):
        x, _ = d.sample(200_000, rng=rng, selection=selection)
        mean = w @ p
        cov = 64.0 * np.eye(3) + (p - mean).T @ np.diag(w) @ (p - mean)
        se = np.sqrt(np.diag(cov) / x.shape[0])
        assert np.all(np.abs(x.mean(axis=0) - mean) < 4.5 * se)
        np.testing.assert_allclose(np.cov(x.T), cov, rtol=0.02, atol=2.0)


def test_particle_selection_by_weight() -> None:
    rng = np.random.default_rng(8)
    n = 7
    p = np.arange(n)[:, None] * np.array([[1000.0, 0.0, 0.0]])
    w = rng.uniform(0.05, 1.0, n)
    w /= w.sum()
    d = SE3Density().fit(p, quat.uniform(n, rng), w)
    m = 50_000
    x, _ = d.sample(m, rng=rng)
    counts = np.bincount(np.rint(x[:, 0] / 1000).astype(int), minlength=n)
    assert stats.chisquare(counts, m * w).pvalue > 0.01
    x, _ = d.sample(m, rng=rng, selection="systematic")
    counts = np.bincount(np.rint(x[:, 0] / 1000).astype(int), minlength=n)
    assert np.all(np.abs(counts - m * w) <= 1.0)


def test_mean_density_of_samples_equals_integral_of_square() -> None:
    """E_{x~d}[d(x)] = integral of d^2, in closed form for Gaussian x vMF mixtures."""
    rng = np.random.default_rng(9)
    n = 6
    p = rng.normal(scale=12.0, size=(n, 3))
    mu = quat.uniform(n, rng)
    mu[1] = mu[0] + 0.1 * rng.normal(size=4)
    w = rng.uniform(0.2, 1.0, n)
    kappa = 30.0
    d = SE3Density(sigma_r_rad=sd.sigma_r_from_kappa(kappa)).fit(p, mu, w)
    w = d.weights_
    mu = d.quaternions_
    s2 = d.sigma_t_mm**2
    diff = p[:, None, :] - p[None, :, :]
    pos = np.exp(-np.sum(diff**2, -1) / (4 * s2)) / (4 * math.pi * s2) ** 1.5
    c = math.exp(float(sd.log_vmf_normalizer_s3(kappa)))

    def inv_c4(k: np.ndarray) -> np.ndarray:  # integral of exp(k.q) over S^3 = 1 / C_4(|k|)
        return np.exp(-sd.log_vmf_normalizer_s3(np.maximum(k, 1e-12)))

    plus = np.linalg.norm(mu[:, None, :] + mu[None, :, :], axis=-1) * kappa
    minus = np.linalg.norm(mu[:, None, :] - mu[None, :, :], axis=-1) * kappa
    rot = (c**2 / 4) * 2 * (inv_c4(plus) + inv_c4(minus))
    expected = float(w @ (pos * rot) @ w)
    x, q = d.sample(100_000, rng=rng)
    v = d.evaluate(x, q)
    se = v.std(ddof=1) / math.sqrt(v.size)
    assert abs(v.mean() - expected) < 4 * se
    assert se < 0.02 * expected


def test_aligned_density_moves_with_object() -> None:
    rng = np.random.default_rng(10)
    d = SE3Density().fit(rng.normal(scale=20, size=(30, 3)), quat.uniform(30, rng))
    T = quat.pose_matrix([100.0, -200.0, 50.0], quat.uniform(1, rng)[0])
    a = d.aligned(T)
    x, q = d.sample(500, rng=rng)
    xw = x @ T[:3, :3].T + T[:3, 3]
    qw = quat.multiply(quat.from_matrix(T[:3, :3]), q)
    np.testing.assert_allclose(a.evaluate(xw, qw), d.evaluate(x, q), rtol=1e-9, atol=1e-300)
    R_grasp_world = quat.to_matrix(a.quaternions_)
    want = T[:3, :3] @ quat.to_matrix(d.quaternions_)
    np.testing.assert_allclose(R_grasp_world, want, atol=1e-12)


def test_save_load_roundtrip(tmp_path) -> None:
    rng = np.random.default_rng(11)
    d = SE3Density(sigma_t_mm=7.0, sigma_r_rad=0.2).fit(
        rng.normal(size=(20, 3)), quat.uniform(20, rng), rng.uniform(size=20)
    )
    d.save(tmp_path / "g.npz")
    e = SE3Density.load(tmp_path / "g.npz")
    assert e.get_params() == d.get_params()
    x, q = d.sample(100, rng=rng)
    np.testing.assert_array_equal(e.positions_, d.positions_)
    np.testing.assert_allclose(e.quaternions_, d.quaternions_, rtol=0, atol=1e-15)
    np.testing.assert_allclose(e.evaluate(x, q), d.evaluate(x, q), rtol=1e-12)


def test_a_save_that_fails_midway_leaves_the_old_density_whole(tmp_path, monkeypatch) -> None:
    rng = np.random.default_rng(13)
    old = SE3Density().fit(rng.normal(size=(8, 3)), quat.uniform(8, rng))
    new = SE3Density().fit(rng.normal(size=(9, 3)), quat.uniform(9, rng))
    path = tmp_path / "g.npz"
    old.save(path)

    def broken_savez(file, **arrays) -> None:
        """As a full disk: part of the archive written, then the write fails."""
        opened = open(file, "wb") if isinstance(file, (str, Path)) else file  # noqa: SIM115
        opened.write(b"PK\x03\x04 half an archive")
        opened.flush()
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError, match="No space left"):
        new.save(path)
    monkeypatch.undo()
    np.testing.assert_array_equal(SE3Density.load(path).positions_, old.positions_)
    assert [p.name for p in tmp_path.iterdir()] == ["g.npz"]  # no staging file left
    new.save(path)
    np.testing.assert_array_equal(SE3Density.load(path).positions_, new.positions_)
    new.save(tmp_path / "h")  # as np.savez: the suffix is appended
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.npz", "h.npz"]


def test_bad_inputs_raise_value_error_naming_field() -> None:
    rng = np.random.default_rng(12)
    good_p = rng.normal(size=(5, 3))
    good_q = quat.uniform(5, rng)
    with pytest.raises(ValueError, match=r"quaternions.*zero-length"):
        SE3Density().fit(good_p, np.vstack([good_q[:4], np.zeros(4)]))
    bad_q = good_q.copy()
    bad_q[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"quaternions.*non-finite"):
        SE3Density().fit(good_p, bad_q)
    bad_p = good_p.copy()
    bad_p[0, 0] = np.inf
    with pytest.raises(ValueError, match=r"positions.*non-finite"):
        SE3Density().fit(bad_p, good_q)
    with pytest.raises(ValueError, match=r"positions.*empty"):
        SE3Density().fit(np.zeros((0, 3)), np.zeros((0, 4)))
    with pytest.raises(ValueError, match="weights"):
        SE3Density().fit(good_p, good_q, [1, 1, -1, 1, 1])
    with pytest.raises(ValueError, match="sigma_t_mm"):
        SE3Density(sigma_t_mm=0.0).fit(good_p, good_q)
    with pytest.raises(NotFittedError):
        SE3Density().evaluate(good_p, good_q)
    d = SE3Density(max_samples=1000).fit(good_p, good_q)
    with pytest.raises(ValueError, match="n: must be in"):
        d.sample(1001, rng=rng)
    with pytest.raises(ValueError, match="n: must be in"):
        d.sample(-1, rng=rng)
    with pytest.raises(ValueError, match="n: must be an integer"):
        d.sample(1e12, rng=rng)
    with pytest.raises(ValueError, match=r"quaternions.*zero-length"):
        d.evaluate(good_p, np.zeros((5, 4)))
    with pytest.raises(ValueError, match="T_world_object"):
        d.aligned(np.ones((4, 4)))
    assert d.sample(0, rng=rng)[0].shape == (0, 3)


def test_sample_sorted_is_ordered_by_density() -> None:
    rng = np.random.default_rng(13)
    d = SE3Density().fit(rng.normal(scale=30, size=(50, 3)), quat.uniform(50, rng))
    p, q, dens = d.sample_sorted(300, rng=rng)
    assert np.all(np.diff(dens) <= 0)
    np.testing.assert_allclose(d.evaluate(p, q), dens, rtol=1e-12)
    assert np.max(np.abs(np.linalg.norm(q, axis=1) - 1.0)) < 1e-6
