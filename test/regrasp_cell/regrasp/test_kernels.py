"""Kernels of paper 000 III.B against numerical integration."""

import math

import numpy as np
import pytest
from scipy import integrate

from regrasp_cell.regrasp.kernels import (
    RHO_MM,
    D_a,
    D_s,
    action_group,
    conv_parts,
    cube_radius_of_gyration_mm,
    eta_a,
    eta_s,
    log_conv,
    log_conv_from_parts,
    log_kernel,
    log_norm,
    plain_gaussian,
    sqdist,
    state_group,
)


def test_radius_of_gyration_matches_numerical_integral():
    w = 50.0
    # I / m about the z axis through the centre: mean of x^2 + y^2 over the cube
    val, _ = integrate.dblquad(lambda y, x: x * x + y * y, -w / 2, w / 2, -w / 2, w / 2)
    assert math.sqrt(val / w**2) == pytest.approx(cube_radius_of_gyration_mm(w), rel=1e-10)
    assert pytest.approx(50.0 / math.sqrt(6.0)) == RHO_MM


def test_state_distance_matches_paper_formula():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 3))
    B = rng.normal(size=(4, 3))
    D = sqdist(state_group(7.0), A, B)
    for i in range(5):
        for j in range(4):
            ref = (A[i, 0] - B[j, 0]) ** 2 + (A[i, 1] - B[j, 1]) ** 2 \
                + 2 * 49.0 * (1 - math.cos(A[i, 2] - B[j, 2]))
            assert D[i, j] == pytest.approx(ref, rel=1e-12)
    Da = sqdist(action_group(7.0), A, B)
    ref = (A[1, 0] - B[2, 0]) ** 2 + (A[1, 1] - B[2, 1]) ** 2 + 49.0 * (A[1, 2] - B[2, 2]) ** 2
    assert Da[1, 2] == pytest.approx(ref, rel=1e-12)


@pytest.mark.parametrize("h", [1.5, 6.0, 40.0])
def test_state_kernel_integrates_to_one_over_r2_times_circle(h):
    g = state_group(RHO_MM, theta_range=(-math.pi, math.pi))
    centre = np.array([[1.0, -2.0, 0.4]])
    # x, y: wide trapezoid grid; theta: periodic trapezoid (spectrally accurate)
    xs = np.linspace(1.0 - 9 * h, 1.0 + 9 * h, 91)
    ys = np.linspace(-2.0 - 9 * h, -2.0 + 9 * h, 91)
    th = np.linspace(-math.pi, math.pi, 256, endpoint=False)
    X, Y, T = np.meshgrid(xs, ys, th, indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel(), T.ravel()])
    k = np.exp(log_kernel(g, pts, centre, h))[:, 0].reshape(X.shape)
    total = integrate.trapezoid(integrate.trapezoid(k.sum(axis=2) * (2 * math.pi / 256),
                                                    ys, axis=1), xs)
    assert total == pytest.approx(1.0, rel=1e-6)


@pytest.mark.parametrize("h", [2.0, 10.0])
def test_action_kernel_integrates_to_one(h):
    g = action_group(RHO_MM)
    c = np.array([[3.0, 20.0, 0.7]])

    sa = h / RHO_MM
    axes = [np.linspace(m - 9 * s, m + 9 * s, 91) for m, s in ((3.0, h), (20.0, h), (0.7, sa))]
    D, Z, AL = np.meshgrid(*axes, indexing="ij")
    k = np.exp(log_kernel(g, np.column_stack([D.ravel(), Z.ravel(), AL.ravel()]), c, h))
    k = k[:, 0].reshape(D.shape)
    val = integrate.trapezoid(integrate.trapezoid(integrate.trapezoid(k, axes[2], axis=2),
                                                  axes[1], axis=1), axes[0])
    assert val == pytest.approx(1.0, rel=1e-6)


@pytest.mark.parametrize("h", [0.5, 4.0, 60.0])
def test_log_norm_derivative(h):
    for g in (state_group(), action_group(), *plain_gaussian([state_group()])):
        _, d = log_norm(g, h)
        eps = 1e-6
        fd = (log_norm(g, h * math.exp(eps))[0] - log_norm(g, h * math.exp(-eps))[0]) / (2 * eps)
        assert d == pytest.approx(fd, rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("h", [2.0, 8.0, 50.0])
def test_convolution_closed_form_matches_quadrature(h):
    g = state_group(RHO_MM, theta_range=(-math.pi, math.pi))
    a = np.array([[0.5, 1.0, 0.6]])
    b = np.array([[-1.0, 2.5, -0.9]])
    kappa = RHO_MM**2 / h**2
    # x and y: product of two Gaussians integrates in closed form only in ours; use quad
    fx = integrate.quad(lambda x: math.exp(-((x - 0.5) ** 2 + (x + 1.0) ** 2) / (2 * h * h))
                        / (2 * math.pi * h * h), -60 - 10 * h, 60 + 10 * h, points=[0.5, -1.0])[0]
    fy = integrate.quad(lambda y: math.exp(-((y - 1.0) ** 2 + (y - 2.5) ** 2) / (2 * h * h))
                        / (2 * math.pi * h * h), -60 - 10 * h, 60 + 10 * h, points=[1.0, 2.5])[0]

    def vm(t, mu):
        return math.exp(kappa * (math.cos(t - mu) - 1.0))

    from scipy.special import i0e

    norm_t = 2 * math.pi * float(i0e(kappa))
    ft = integrate.quad(lambda t: vm(t, 0.6) * vm(t, -0.9), -math.pi, math.pi, limit=200,
                        epsabs=0, epsrel=1e-12)[0] / norm_t**2
    ref = fx * fy * ft
    ours = math.exp(log_conv(g, a, b, h)[0, 0])
    assert ours == pytest.approx(ref, rel=1e-8)


def test_convolution_gradient_matches_finite_difference():
    rng = np.random.default_rng(3)
    A = np.column_stack([rng.normal(0, 3, 6), rng.normal(0, 3, 6), rng.uniform(-3, 3, 6)])
    for g in (state_group(RHO_MM, theta_range=(-math.pi, math.pi)), action_group()):
        parts = conv_parts(g, A, A)
        for h in (1.0, 5.0, 30.0):
            _, grad = log_conv_from_parts(g, parts, h, with_grad=True)
            eps = 1e-6
            fd = (log_conv_from_parts(g, parts, h * math.exp(eps))[0]
                  - log_conv_from_parts(g, parts, h * math.exp(-eps))[0]) / (2 * eps)
            np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7)


def test_paper_named_helpers_agree_with_generic_kernels():
    rng = np.random.default_rng(9)
    A = rng.normal(size=(4, 3))
    B = rng.normal(size=(3, 3))
    np.testing.assert_allclose(D_s(A, B), sqdist(state_group(), A, B))
    np.testing.assert_allclose(D_a(A, B), sqdist(action_group(), A, B))
    for h in (1.0, 7.0):
        assert math.log(eta_s(RHO_MM, h)) == pytest.approx(log_norm(state_group(), h)[0])
        assert math.log(eta_a(RHO_MM, h)) == pytest.approx(log_norm(action_group(), h)[0])
    # eta_s by quadrature of the unnormalized kernel: Gaussian in x, y times the theta integral
    h = 3.0
    th = integrate.quad(lambda t: math.exp(-RHO_MM**2 * (1 - math.cos(t)) / h**2),
                        -math.pi, math.pi, epsrel=1e-12)[0]
    assert eta_s(RHO_MM, h) == pytest.approx(2 * math.pi * h * h * th, rel=1e-9)
