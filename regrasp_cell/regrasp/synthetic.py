"""Regrasp-shaped synthetic data (for tests and benchmarks; not a physics model).

s = (x, y, theta): a few mm and theta uniform on [-pi/4, pi/4]; a = (d, z, alpha) uniform over
the given ranges; grasped with a smooth probability around the geometric rule |d - q| <= g;
s' from the geometric formula plus one of two offset modes and noise (multimodal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from .geometric import GeometricModel


def fold_theta(theta: np.ndarray) -> np.ndarray:
    """Fold angles into [-pi/4, pi/4) by the cube's quarter-turn symmetry."""
    return np.mod(np.asarray(theta) + math.pi / 4.0, math.pi / 2.0) - math.pi / 4.0


@dataclass
class SyntheticRegrasp:
    s: np.ndarray
    a: np.ndarray
    grasped: np.ndarray
    s_next: np.ndarray
    p_true: np.ndarray


def p_grasped_true(s: np.ndarray, a: np.ndarray, *, c_mm: float = 20.0, g_mm: float = 14.0,
                   softness_mm: float = 3.0) -> np.ndarray:
    """Known P(grasped | s, a) of the synthetic problem."""
    q = GeometricModel(c_mm=c_mm, w_mm=50.0, g_mm=g_mm).q(s)
    return expit((g_mm - np.abs(a[:, 0] - q)) / softness_mm)


def make_regrasp_data(n: int, *, seed: int, c_mm: float = 20.0, g_mm: float = 14.0,
                      d_range: tuple[float, float] = (0.0, 40.0),
                      z_range: tuple[float, float] = (10.0, 40.0),
                      alpha_range: tuple[float, float] = (0.0, math.pi / 2)) -> SyntheticRegrasp:
    rng = np.random.default_rng(seed)
    s = np.column_stack([rng.normal(0.0, 3.0, n), rng.normal(0.0, 4.0, n),
                         rng.uniform(-math.pi / 4, math.pi / 4, n)])
    a = np.column_stack([rng.uniform(*d_range, n), rng.uniform(*z_range, n),
                         rng.uniform(*alpha_range, n)])
    p = p_grasped_true(s, a, c_mm=c_mm, g_mm=g_mm)
    grasped = rng.uniform(size=n) < p
    geo = GeometricModel(c_mm=c_mm, w_mm=50.0, g_mm=g_mm).predict_s_next(s, a)
    mode = rng.uniform(size=n) < 0.35
    sn = geo.copy()
    sn[:, 0] += np.where(mode, 9.0, 0.0) + rng.normal(0.0, 1.5, n)
    sn[:, 1] += rng.normal(0.0, 1.5, n)
    sn[:, 2] = fold_theta(sn[:, 2] + np.where(mode, 0.35, 0.0) + rng.normal(0.0, 0.05, n))
    return SyntheticRegrasp(s, a, grasped, sn, p)
