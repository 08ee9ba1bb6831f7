"""Importance-sampled empirical grasp densities (paper 001, sections 4.2-4.4).

Grasps are executed from an initial density h (built from visual cues, section 4.3); the
successful ones, T' = {x_i}, follow p(s | x) h(x). Weighting them by

    w_i = 1 / (h(x_i) + C)                                         (eq. 15)

gives a particle set T'' whose KDE (eq. 1) is the empirical grasp density. C = 0 is eq. 14
(uniform pose prior, unbiased, slow to converge where h has light tails); a large C makes the
weights uniform (p_X ~ h). The paper sets C to "the peak value of the kernels supporting h(x)
divided by the number of kernels": ``paper_constant(h) = K(mu, mu) / n_h``, the peak of one
kernel (unweighted, eq. 2) over the particle count of h, which for equal weights is also the
peak contribution of one weighted particle.

h and the grasps must be expressed in the same (object) frame.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from grasp_density import quaternion as quat
from grasp_density.errors import bad_field
from grasp_density.se3_density import SE3Density


def paper_constant(h: SE3Density) -> float:
    """C of section 4.4: peak value of h's kernels divided by its number of kernels."""
    h._check_fitted()
    return h.peak_kernel_value_ / h.n_particles_


def resolve_constant(h: SE3Density, C: float | str) -> float:
    """C as a number: ``"paper"`` -> ``paper_constant(h)``, else a finite value >= 0."""
    if isinstance(C, str):
        if C != "paper":
            raise bad_field("C", "must be 'paper' or a finite number >= 0", C)
        return paper_constant(h)
    if isinstance(C, bool) or not isinstance(C, int | float | np.floating):
        raise bad_field("C", "must be 'paper' or a finite number >= 0", C)
    if not math.isfinite(C) or C < 0:
        raise bad_field("C", "must be 'paper' or a finite number >= 0", C)
    return float(C)


def importance_weights(
    h: SE3Density, positions: ArrayLike, quaternions: ArrayLike, *, C: float | str = "paper"
) -> NDArray[np.float64]:
    """Raw weights 1 / (h(x_i) + C) of eq. 15 for successful grasps x_i (not normalized).

    With C = 0 and a grasp where h is exactly zero (far outside its support) the weight would
    be infinite: that raises, since such a grasp cannot have been drawn from h.
    """
    c = resolve_constant(h, C)
    p = quat.as_positions(positions, "positions")
    q = quat.as_quaternions(quaternions, "quaternions")
    if p.shape[0] == 0:
        raise bad_field("positions", "no successful grasps", p)
    if q.shape[0] != p.shape[0]:
        raise bad_field("quaternions", f"needs {p.shape[0]} rows like positions", q)
    hx = h.evaluate(p, q)
    denom = hx + c
    if np.any(denom <= 0):
        bad = int(np.flatnonzero(denom <= 0)[0])
        raise bad_field("positions", f"h(x) is zero at grasp {bad} and C = 0", p)
    return 1.0 / denom


def empirical_density(
    h: SE3Density,
    positions: ArrayLike,
    quaternions: ArrayLike,
    *,
    C: float | str = "paper",
    sigma_t_mm: float | None = None,
    sigma_r_rad: float | None = None,
) -> SE3Density:
    """The empirical density T'' (section 4.2 step 4): successes weighted by eq. 15.

    Bandwidths default to those of h; other parameters are copied from h.
    """
    w = importance_weights(h, positions, quaternions, C=C)
    params = h.get_params()
    if sigma_t_mm is not None:
        params["sigma_t_mm"] = sigma_t_mm
    if sigma_r_rad is not None:
        params["sigma_r_rad"] = sigma_r_rad
    return SE3Density(**params).fit(positions, quaternions, w)


def effective_sample_size(weights: ArrayLike) -> float:
    """Kish's effective sample size (sum w)^2 / sum w^2 of importance weights."""
    w = np.asarray(weights, dtype=np.float64)
    if w.size == 0 or not np.all(np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
        raise bad_field("weights", "must be finite, non-negative, not all zero", w)
    return float(w.sum() ** 2 / np.sum(w * w))
