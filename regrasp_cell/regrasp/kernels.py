"""Kernels of paper 000, section III.B: distances D_s, D_a, normalizers eta_s, eta_a.

A kernel is a product over *groups* of coordinates; each group has one bandwidth h (mm) and a
squared distance that is a sum over its coordinates:

- linear coordinate with scale sigma:   (sigma * (u1 - u2))**2      (sigma = rho for alpha)
- angular coordinate with radius rho:   2 rho**2 (1 - cos(u1 - u2))  (theta, wrap-around)

K_h(u1, u2) = exp(-D(u1, u2) / (2 h**2)) / eta(h).  A linear coordinate is a Gaussian with
standard deviation h / sigma, normalizer sqrt(2 pi) h / sigma.  An angular coordinate is a von
Mises kernel with kappa = rho**2 / h**2 and normalizer 2 pi I0(kappa) exp(-kappa) (= 2 pi
i0e(kappa)), on [-pi, pi).  So D_s with rho gives eta_s = 2 pi h**2 * 2 pi i0e(rho**2/h**2),
and D_a (alpha scaled by rho, alpha on the real line) gives eta_a = (2 pi)**1.5 h**3 / rho.

rho is the radius of gyration of the cube about an axis through its centre: for a solid cube of
side w every such axis has I = m w**2 / 6, so rho = w / sqrt(6) (20.41 mm for the 50 mm cube).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import i0e, i1e

CUBE_SIDE_MM = 50.0
LOG_2PI = math.log(2.0 * math.pi)


def cube_radius_of_gyration_mm(side_mm: float = CUBE_SIDE_MM) -> float:
    """Radius of gyration of a solid cube about an axis through its centre: w / sqrt(6)."""
    return float(side_mm) / math.sqrt(6.0)


RHO_MM = cube_radius_of_gyration_mm()


@dataclass(frozen=True)
class Coord:
    """One coordinate: `kind` is "linear" (scale multiplies it) or "angular" (scale = rho, mm).

    low/high are the accepted input range (validation only).
    """

    name: str
    kind: str = "linear"
    scale: float = 1.0
    low: float = -math.inf
    high: float = math.inf

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "scale": self.scale,
                "low": _enc(self.low), "high": _enc(self.high)}

    @classmethod
    def from_dict(cls, d: dict) -> Coord:
        return cls(name=d["name"], kind=d["kind"], scale=float(d["scale"]),
                   low=_dec(d["low"]), high=_dec(d["high"]))


@dataclass(frozen=True)
class KernelGroup:
    """Coordinates that share one bandwidth (D_s with h1, D_a with h2, ...)."""

    name: str
    coords: tuple[Coord, ...]

    @property
    def dim(self) -> int:
        return len(self.coords)

    def to_dict(self) -> dict:
        return {"name": self.name, "coords": [c.to_dict() for c in self.coords]}

    @classmethod
    def from_dict(cls, d: dict) -> KernelGroup:
        return cls(name=d["name"], coords=tuple(Coord.from_dict(c) for c in d["coords"]))


def _enc(v: float) -> float | str:
    return v if math.isfinite(v) else ("inf" if v > 0 else "-inf")


def _dec(v: float | str) -> float:
    return float(v)


def state_group(rho_mm: float = RHO_MM, *, name: str = "state",
                theta_range: tuple[float, float] = (-math.pi / 4, math.pi / 4)) -> KernelGroup:
    """D_s of III.B: x, y in mm, theta in rad with the cosine wrap-around term (radius rho)."""
    return KernelGroup(name, (
        Coord("x_mm"), Coord("y_mm"),
        Coord("theta_rad", "angular", float(rho_mm), *theta_range),
    ))


def action_group(rho_mm: float = RHO_MM, *, name: str = "action",
                 alpha_range: tuple[float, float] = (-math.pi, math.pi)) -> KernelGroup:
    """D_a of III.B: d, z in mm, alpha in rad scaled by rho (a linear coordinate)."""
    return KernelGroup(name, (
        Coord("d_mm"), Coord("z_mm"),
        Coord("alpha_rad", "linear", float(rho_mm), *alpha_range),
    ))


def state_action_groups(state: KernelGroup | None, action: KernelGroup | None,
                        rho_mm: float) -> tuple[KernelGroup, KernelGroup]:
    """The given state and action kernel groups, or the paper's D_s and D_a with radius rho."""
    return (state if state is not None else state_group(rho_mm),
            action if action is not None else action_group(rho_mm))


def platform_pose_group(rho_mm: float = RHO_MM, *, name: str = "platform_pose",
                        theta_range: tuple[float, float] = (-math.pi / 4, math.pi / 4)
                        ) -> KernelGroup:
    """Platform condition (Table I, row 2): the cube's planar pose on the platform, D_s form."""
    return KernelGroup(name, (
        Coord("px_mm"), Coord("py_mm"),
        Coord("ptheta_rad", "angular", float(rho_mm), *theta_range),
    ))


def D_s(s1: np.ndarray, s2: np.ndarray, rho_mm: float = RHO_MM) -> np.ndarray:  # noqa: N802
    """Paper's D_s, pairwise: |xy1 - xy2|^2 + 2 rho^2 (1 - cos(theta1 - theta2)), mm^2."""
    return sqdist(state_group(rho_mm, theta_range=(-math.inf, math.inf)), s1, s2)


def D_a(a1: np.ndarray, a2: np.ndarray, rho_mm: float = RHO_MM) -> np.ndarray:  # noqa: N802
    """Paper's D_a, pairwise: |(d, z, rho alpha)_1 - (d, z, rho alpha)_2|^2, mm^2."""
    return sqdist(action_group(rho_mm, alpha_range=(-math.inf, math.inf)), a1, a2)


def eta_s(rho_mm: float, h_mm: float) -> float:
    """Normalizer of K^s_h over R^2 x [-pi, pi): 2 pi h^2 * 2 pi I0(kappa) e^-kappa."""
    return 2.0 * math.pi * h_mm**2 * 2.0 * math.pi * float(i0e(rho_mm**2 / h_mm**2))


def eta_a(rho_mm: float, h_mm: float) -> float:
    """Normalizer of K^a_h over R^3 (alpha scaled by rho): (2 pi)^1.5 h^3 / rho."""
    return (2.0 * math.pi) ** 1.5 * h_mm**3 / rho_mm


def plain_gaussian(groups: Sequence[KernelGroup]) -> tuple[KernelGroup, ...]:
    """Plain-Gaussian mode: every coordinate its own group, linear, scale 1 (statsmodels' kernel).

    Input ranges are kept so validation stays the same.
    """
    out = []
    for g in groups:
        for c in g.coords:
            out.append(KernelGroup(f"{g.name}.{c.name}",
                                   (Coord(c.name, "linear", 1.0, c.low, c.high),)))
    return tuple(out)


def per_coordinate(groups: Sequence[KernelGroup]) -> tuple[KernelGroup, ...]:
    """Every coordinate its own group, with the paper's kernel for it (von Mises in theta,
    alpha scaled by rho), so each gets its own bandwidth: an extension of III.B that lets the
    bandwidth search widen a coordinate the outcome does not depend on."""
    return tuple(KernelGroup(f"{g.name}.{c.name}", (c,)) for g in groups for c in g.coords)


def total_dim(groups: Sequence[KernelGroup]) -> int:
    return sum(g.dim for g in groups)


def column_slices(groups: Sequence[KernelGroup]) -> list[slice]:
    """Column range of each group in the stacked data matrix."""
    out, start = [], 0
    for g in groups:
        out.append(slice(start, start + g.dim))
        start += g.dim
    return out


def sqdist(group: KernelGroup, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Pairwise D_g(A_i, B_j), shape (len(A), len(B)), in mm^2."""
    A = np.atleast_2d(A)
    B = np.atleast_2d(B)
    out = np.zeros((A.shape[0], B.shape[0]))
    for j, c in enumerate(group.coords):
        diff = A[:, j, None] - B[None, :, j]
        if c.kind == "angular":
            out += (2.0 * c.scale**2) * (1.0 - np.cos(diff))
        else:
            out += (c.scale * diff) ** 2
    return out


def log_norm(group: KernelGroup, h: float) -> tuple[float, float]:
    """log eta_g(h) and its derivative d log eta / d log h (exact, i0e/i1e for stability)."""
    val, der = 0.0, 0.0
    for c in group.coords:
        if c.kind == "angular":
            kappa = c.scale**2 / h**2
            r = float(i0e(kappa))
            val += LOG_2PI + math.log(r)
            der += 2.0 * kappa * (1.0 - float(i1e(kappa)) / r)
        else:
            val += 0.5 * LOG_2PI + math.log(h / c.scale)
            der += 1.0
    return val, der


def log_kernel(group: KernelGroup, A: np.ndarray, B: np.ndarray, h: float) -> np.ndarray:
    """log K_h(A_i, B_j) including the normalizer."""
    return -sqdist(group, A, B) / (2.0 * h * h) - log_norm(group, h)[0]


def conv_parts(group: KernelGroup, A: np.ndarray, B: np.ndarray) -> dict:
    """Bandwidth-free pair matrices for log_conv_from_parts (computed once per data set).

    "lin": sum over linear coordinates of (sigma * diff)^2; "ang": per angular coordinate
    (rho, |cos(diff / 2)|).
    """
    A = np.atleast_2d(A)
    B = np.atleast_2d(B)
    lin = np.zeros((A.shape[0], B.shape[0]))
    ang = []
    for j, c in enumerate(group.coords):
        diff = A[:, j, None] - B[None, :, j]
        if c.kind == "angular":
            ang.append((c.scale, np.abs(np.cos(0.5 * diff))))
        else:
            lin += (c.scale * diff) ** 2
    return {"lin": lin, "ang": ang}


def log_conv_from_parts(group: KernelGroup, parts: dict, h: float, *, with_grad: bool = False):
    """log of the convolution  int K_h(u, A_i) K_h(u, B_j) du  in closed form, pairwise.

    Linear: Gaussian with variance 2 h^2 / sigma^2.  Angular: the product of two von Mises
    kernels integrates to 2 pi I0(|kappa e^{ia} + kappa e^{ib}|) / (2 pi I0(kappa))^2 =
    i0e(2 kappa c) exp(-2 kappa (1 - c)) / (2 pi i0e(kappa)^2) with c = |cos((a - b) / 2)|.
    Returns (value, d value / d log h) with the derivative None unless with_grad.
    """
    lin = parts["lin"]
    const = 0.0
    for c in group.coords:
        if c.kind != "angular":
            const += 0.5 * math.log(4.0 * math.pi) + math.log(h / c.scale)
    n_lin = sum(1 for c in group.coords if c.kind != "angular")
    val = lin * (-1.0 / (4.0 * h * h))
    val -= const
    grad = None
    if with_grad:
        grad = lin * (1.0 / (2.0 * h * h))
        grad -= n_lin
    for rho, cc in parts["ang"]:
        kappa = rho**2 / h**2
        x = cc * (2.0 * kappa)
        r0 = i0e(x)
        rk0 = float(i0e(kappa))
        if with_grad:
            # d/dkappa of log i0e(2 kappa c) - 2 kappa (1 - c) - 2 log i0e(kappa)
            # = 2 (c i1e(x)/i0e(x) - i1e(kappa)/i0e(kappa)); dkappa/dlog h = -2 kappa
            t = i1e(x)
            t /= r0
            t *= cc
            t -= float(i1e(kappa)) / rk0
            t *= -4.0 * kappa
            grad += t
        np.log(r0, out=r0)
        val += r0
        np.subtract(1.0, cc, out=x)
        x *= 2.0 * kappa
        val -= x
        val -= LOG_2PI + 2.0 * math.log(rk0)
    return val, grad


def log_conv(group: KernelGroup, A: np.ndarray, B: np.ndarray, h: float) -> np.ndarray:
    """log int K_h(u, A_i) K_h(u, B_j) du, pairwise (see log_conv_from_parts)."""
    return log_conv_from_parts(group, conv_parts(group, A, B), h)[0]


def rule_of_thumb(group: KernelGroup, X: np.ndarray, n: int, d_total: int) -> float:
    """Scott-style start 1.06 * sigma * n^(-1/(4+d)), sigma = RMS of the scaled coordinate stds."""
    stds = []
    for j, c in enumerate(group.coords):
        col = X[:, j]
        if c.kind == "angular":
            R = np.hypot(np.mean(np.cos(col)), np.mean(np.sin(col)))
            sd = math.sqrt(max(-2.0 * math.log(max(R, 1e-300)), 0.0))
        else:
            sd = float(np.std(col))
        stds.append(c.scale * sd)
    sigma = math.sqrt(np.mean(np.square(stds)))
    if not sigma > 0:
        sigma = 1.0
    return 1.06 * sigma * n ** (-1.0 / (4.0 + d_total))
