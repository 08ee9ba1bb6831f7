"""SE(3) grasp densities: kernel, evaluation, sampling (paper 001, section 3.1).

A density is a weighted particle set ``{(lambda_i, theta_i), w_i}`` (positions in mm, unit
quaternions x, y, z, w, weights summing to 1) and is evaluated by KDE, eq. 1,

    d(x) = sum_i w_i K_{x_i, sigma}(x),

with the kernel of eq. 2-3: an isotropic trivariate Gaussian in position (``sigma_t_mm``) times
a pair of antipodal von Mises-Fisher densities on S^3,

    Theta(q) = C_4(kappa) / 2 * (exp(kappa mu.q) + exp(-kappa mu.q)),
    C_4(kappa) = kappa / (4 pi^2 I_1(kappa)),

normalized over S^3 with its surface measure (total area 2 pi^2), so that d integrates to 1
over R^3 x S^3. (As a density over SO(3), identifying q and -q, it is twice that.)

Bandwidth in rotation: ``sigma_r_rad`` is the standard deviation, per axis, of the rotation
vector of the kernel's rotation noise. Near its mean, a vMF on S^3 is a Gaussian in the three
tangent coordinates of the quaternion with variance 1/kappa, since
exp(kappa (mu.q - 1)) = exp(-kappa (1 - cos psi)) ~ exp(-kappa psi^2 / 2) for the half-angle
psi; a rotation vector is twice the quaternion's tangent vector, hence

    kappa = 4 / sigma_r^2,     (5 deg -> kappa = 525).

This matches ``sigma_t_mm``, the per-axis standard deviation in position (10 mm, section 3.1).

Evaluation trick: with the embedding e(lambda, q) = (lambda / sigma_t, sqrt(kappa) q) in R^7,
each half of the kernel is an exact Gaussian there:

    N(lambda) exp(kappa (mu.q - 1)) = N0 exp(-|e(x) - e(mu)|^2 / 2),

so a 7-D kd-tree radius search (scipy cKDTree, dual tree) finds all kernel halves above
exp(-c^2 / 2) of their peak, pruning positions and orientations together
(``truncation_sigmas`` = c, default 5). A tree on positions alone, as Nuklei uses, leaves
~19x more candidate pairs (1.9M vs 0.1M for 10k queries x 1k edge particles), since
orientations differ among particles close in space. Each omitted half is below exp(-c^2/2)
of its peak and the weights sum to 1, so

    |d_tree(x) - d(x)| <= 2 exp(-c^2 / 2) N0 C_4 e^kappa / 2 <= 2 exp(-c^2/2) K_peak

(``truncation_bound``; 7.5e-6 K_peak at c = 5). ``method="auto"`` uses the dense all-pairs
evaluation (blockwise matrix products, exact) when queries x particles <= 2^17 and the tree
otherwise; measured here, the tree is about 2x faster than dense at 10k x 1k.
"""

from __future__ import annotations

import itertools
import math
import os
import tempfile
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.special import ive

from grasp_density import quaternion as quat
from grasp_density.errors import NotFittedError, bad_field

DEFAULT_SIGMA_T_MM = 10.0
DEFAULT_SIGMA_R_RAD = math.radians(5.0)
DEFAULT_TRUNCATION_SIGMAS = 5.0
DEFAULT_MAX_SAMPLES = 10_000_000
DEFAULT_MAX_QUERIES = 10_000_000
FORMAT_VERSION = 1
NPZ_SUFFIX = ".npz"

# Above this kappa the far antipodal half exp(-kappa (1 + |mu.q|)) is below e^-40 of the peak:
# dropped in dense evaluation (its contribution is below float64 resolution of the peak).
_KAPPA_DROP_FAR_HALF = 40.0
_DENSE_BLOCK = 1 << 19
_TREE_QUERY_CHUNK = 1 << 16
_SAMPLE_CHUNK = 1 << 18


def kappa_from_sigma_r(sigma_r_rad: float) -> float:
    """vMF concentration on S^3 for a per-axis rotation deviation ``sigma_r_rad``."""
    return 4.0 / float(sigma_r_rad) ** 2


def sigma_r_from_kappa(kappa: float) -> float:
    """Inverse of ``kappa_from_sigma_r``."""
    return 2.0 / math.sqrt(float(kappa))


def log_vmf_normalizer_s3(kappa: ArrayLike) -> NDArray[np.float64]:
    """log C_4(kappa) = log(kappa / (4 pi^2 I_1(kappa))), finite for large kappa (via ive)."""
    k = np.asarray(kappa, dtype=np.float64)
    return np.log(k) - math.log(4.0 * math.pi**2) - np.log(ive(1, k)) - k


def antipodal_vmf_pdf(q: ArrayLike, mu: ArrayLike, kappa: float) -> NDArray[np.float64]:
    """Theta_{mu, kappa}(q) of eq. 3 (broadcast over leading axes; q and -q give the same)."""
    m = np.abs(np.sum(np.asarray(q, dtype=np.float64) * np.asarray(mu, dtype=np.float64), -1))
    log_c = log_vmf_normalizer_s3(kappa)
    return 0.5 * np.exp(log_c + kappa * m) * (1.0 + np.exp(-2.0 * kappa * m))


def gaussian_pdf(x: ArrayLike, mu: ArrayLike, sigma_t_mm: float) -> NDArray[np.float64]:
    """Isotropic trivariate normal N_{mu, sigma_t}(x) in 1/mm^3 (broadcast)."""
    d2 = np.sum((np.asarray(x, dtype=np.float64) - np.asarray(mu, dtype=np.float64)) ** 2, -1)
    return np.exp(-0.5 * d2 / sigma_t_mm**2) / (2.0 * math.pi * sigma_t_mm**2) ** 1.5


def peak_kernel_value(sigma_t_mm: float, kappa: float) -> float:
    """K_{mu, sigma}(mu), the peak value of one (unweighted) SE(3) kernel of eq. 2."""
    return _half_peak(sigma_t_mm, kappa) * (1.0 + math.exp(-2.0 * kappa))


def _half_peak(sigma_t_mm: float, kappa: float) -> float:
    """N0 * C_4 e^kappa / 2: peak of one antipodal half, the factor of the 7-D Gaussians."""
    log_c = float(log_vmf_normalizer_s3(kappa))
    return math.exp(log_c + kappa) / 2.0 / (2.0 * math.pi * sigma_t_mm**2) ** 1.5


def truncation_bound(sigma_t_mm: float, kappa: float, truncation_sigmas: float) -> float:
    """Upper bound on |d_truncated(x) - d(x)| for any x (1/mm^3 per unit S^3 measure).

    Each omitted kernel half is below exp(-c^2/2) of its peak and the weights sum to 1.
    """
    return 2.0 * math.exp(-0.5 * truncation_sigmas**2) * _half_peak(sigma_t_mm, kappa)


def wood_cos_angle(n: int, kappa: float, rng: np.random.Generator) -> NDArray[np.float32]:
    """Return 1 - W for n draws of W = mu.q, q ~ vMF(mu, kappa) on S^3 (Wood 1994).

    Hand-written and vectorized: scipy's vonmises_fisher draws for one mean direction per call,
    which is far too slow with one mean per sample. Returned as 1 - W (float32) so that it keeps
    full relative precision for large kappa. Beta(3/2, 3/2) is drawn as (1 + t) / 2 with t the
    abscissa of a uniform point in the unit disk (its density is proportional to sqrt(1 - t^2)).
    """
    b = 3.0 / (2.0 * kappa + math.sqrt(4.0 * kappa**2 + 9.0))
    one_minus_x0 = 2.0 * b / (1.0 + b)
    x0 = 1.0 - one_minus_x0
    log_one_minus_x0_sq = math.log(4.0 * b) - 2.0 * math.log1p(b)
    out = np.empty(n, dtype=np.float32)
    todo = None
    while todo is None or todo.size:
        k = n if todo is None else todo.size
        u = rng.random((3, k), dtype=np.float32)
        z = np.sqrt(u[0])
        z *= np.cos(np.float32(2.0 * np.pi) * u[1])
        z += 1.0
        z *= 0.5
        om_w = np.float32(2.0 * b) * z / (1.0 - np.float32(1.0 - b) * z)
        log_accept = np.log(np.float32(one_minus_x0) + np.float32(x0) * om_w)
        log_accept -= np.float32(log_one_minus_x0_sq)
        log_accept *= 3.0
        log_accept += np.float32(kappa) * (np.float32(one_minus_x0) - om_w)
        reject = np.log(1.0 - u[2]) > log_accept
        if todo is None:
            out[:] = om_w
            todo = np.flatnonzero(reject)
        else:
            out[todo[~reject]] = om_w[~reject]
            todo = todo[reject]
    return out


def sample_vmf_s3(
    mu: ArrayLike, kappa: float, rng: np.random.Generator, antipodal: bool = True
) -> NDArray[np.float64]:
    """One vMF draw on S^3 per mean in ``mu`` (n, 4); random sign flip if ``antipodal``.

    A draw around the identity (0, 0, 0, 1) is rotated onto mu by left quaternion
    multiplication, an orthogonal map of R^4 taking the identity to mu.
    """
    mu = np.atleast_2d(np.asarray(mu, dtype=np.float64))
    local = np.stack(_local_vmf(mu.shape[0], kappa, rng), axis=-1).astype(np.float64)
    q = quat.multiply(mu, local)
    if antipodal:
        q[rng.random(q.shape[0]) < 0.5] *= -1.0
    return q


def _local_vmf(n: int, kappa: float, rng: np.random.Generator) -> tuple[NDArray, ...]:
    """Columns (x, y, z, w), float32, of vMF draws around the identity (0, 0, 0, 1)."""
    om_w = wood_cos_angle(n, kappa, rng)
    u = rng.random((2, n), dtype=np.float32)
    cz = u[0] * 2.0
    cz -= 1.0
    phi = u[1] * np.float32(2.0 * np.pi)
    sin_psi = np.sqrt(om_w * (2.0 - om_w))
    rho = np.sqrt(1.0 - cz * cz)
    rho *= sin_psi
    return (
        rho * np.cos(phi),
        rho * np.sin(phi),
        sin_psi * cz,
        1.0 - om_w,
    )


def _mu_times_local(table: NDArray, idx: NDArray, local: tuple, out: NDArray) -> None:
    """out = table.T[idx] * local (Hamilton product), columnwise with few temporaries.

    ``table`` is (4, n) so that each column gather reads one contiguous row. Computed in
    float32 (measured 2x faster than float64 here): the result has |q| within 1e-6 of 1.
    """
    ax, ay, az, aw = (np.take(table[k], idx) for k in range(4))
    bx, by, bz, bw = local
    for col, terms in enumerate(
        (
            ((aw, bx), (ax, bw), (ay, bz), (az, by)),
            ((aw, by), (ay, bw), (az, bx), (ax, bz)),
            ((aw, bz), (az, bw), (ax, by), (ay, bx)),
        )
    ):
        t = terms[0][0] * terms[0][1]
        t += terms[1][0] * terms[1][1]
        t += terms[2][0] * terms[2][1]
        t -= terms[3][0] * terms[3][1]
        out[:, col] = t
    t = aw * bw
    t -= ax * bx
    t -= ay * by
    t -= az * bz
    out[:, 3] = t


def _tree(points: NDArray) -> cKDTree:
    """kd-tree with sliding-midpoint splits: measured ~25 % faster here than scipy's default
    median splits for the 7-D dual-tree search (cheaper to build, same pairs)."""
    return cKDTree(points, leafsize=32, balanced_tree=False, compact_nodes=False)


def _alias_table(weights: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Walker/Vose alias table: O(1) weighted draws (numpy's choice is a binary search).

    Hand-written: no numpy/scipy sampler draws in O(1); rng.choice measured 65 ns per draw.
    """
    n = weights.size
    prob = weights * n
    alias = np.arange(n)
    small = [i for i in range(n) if prob[i] < 1.0]
    large = [i for i in range(n) if prob[i] >= 1.0]
    while small and large:
        s = small.pop()
        g = large[-1]
        alias[s] = g
        prob[g] -= 1.0 - prob[s]
        if prob[g] < 1.0:
            small.append(large.pop())
    for i in itertools.chain(small, large):
        prob[i] = 1.0
    return prob, alias


class SE3Density:
    """Kernel density on SE(3) with weighted particles (eq. 1-3 of paper 001).

    Parameters (stored only; validated in ``fit``):
    sigma_t_mm: position bandwidth, per-axis standard deviation in mm (default 10 mm).
    sigma_r_rad: rotation bandwidth, per-axis standard deviation of the rotation vector in rad
        (default 5 deg); kappa = 4 / sigma_r^2.
    truncation_sigmas: cut-off c of the kd-tree evaluation, in the 7-D embedding's sigmas.
    method: "auto" (tree when it pays), "tree" or "dense".
    max_samples / max_queries: bounds on one call's sample count and query count.
    """

    def __init__(
        self,
        *,
        sigma_t_mm: float = DEFAULT_SIGMA_T_MM,
        sigma_r_rad: float = DEFAULT_SIGMA_R_RAD,
        truncation_sigmas: float = DEFAULT_TRUNCATION_SIGMAS,
        method: str = "auto",
        max_samples: int = DEFAULT_MAX_SAMPLES,
        max_queries: int = DEFAULT_MAX_QUERIES,
    ) -> None:
        self.sigma_t_mm = sigma_t_mm
        self.sigma_r_rad = sigma_r_rad
        self.truncation_sigmas = truncation_sigmas
        self.method = method
        self.max_samples = max_samples
        self.max_queries = max_queries

    # ------------------------------------------------------------------ fitting
    def get_params(self) -> dict[str, object]:
        """Constructor arguments (scikit-learn style)."""
        return {
            "sigma_t_mm": self.sigma_t_mm,
            "sigma_r_rad": self.sigma_r_rad,
            "truncation_sigmas": self.truncation_sigmas,
            "method": self.method,
            "max_samples": self.max_samples,
            "max_queries": self.max_queries,
        }

    def fit(
        self, positions: ArrayLike, quaternions: ArrayLike, weights: ArrayLike | None = None
    ) -> SE3Density:
        """Store the particles (positions mm (n, 3), quaternions (n, 4)) and normalized weights."""
        self._validate_params()
        p = quat.as_positions(positions, "positions")
        q = quat.as_quaternions(quaternions, "quaternions")
        if p.shape[0] == 0:
            raise bad_field("positions", "empty particle set", p)
        if q.shape[0] != p.shape[0]:
            raise bad_field("quaternions", f"needs {p.shape[0]} rows like positions", q)
        if weights is None:
            w = np.full(p.shape[0], 1.0 / p.shape[0])
        else:
            w = np.asarray(weights, dtype=np.float64).reshape(-1)
            if w.shape[0] != p.shape[0]:
                raise bad_field("weights", f"needs {p.shape[0]} entries like positions", w)
            if not np.all(np.isfinite(w)) or np.any(w < 0):
                raise bad_field("weights", "must be finite and non-negative", w)
            total = w.sum()
            if not total > 0:
                raise bad_field("weights", "sum to zero", w)
            w = w / total
        self.positions_ = p
        self.quaternions_ = quat.canonical(q)
        self.weights_ = w
        self.kappa_ = kappa_from_sigma_r(self.sigma_r_rad)
        self.n_particles_ = p.shape[0]
        self.peak_kernel_value_ = peak_kernel_value(self.sigma_t_mm, self.kappa_)
        self.truncation_bound_ = truncation_bound(
            self.sigma_t_mm, self.kappa_, self.truncation_sigmas
        )
        self._alias = None
        self._embedding = None
        self._signed = None
        return self

    def _validate_params(self) -> None:
        for name in ("sigma_t_mm", "sigma_r_rad", "truncation_sigmas"):
            value = getattr(self, name)
            if not isinstance(value, int | float | np.floating) or not math.isfinite(value):
                raise bad_field(name, "must be a finite number", value)
            if value <= 0:
                raise bad_field(name, "must be positive", value)
        if self.sigma_r_rad > math.pi:
            raise bad_field("sigma_r_rad", "must be at most pi", self.sigma_r_rad)
        if self.method not in ("auto", "tree", "dense"):
            raise bad_field("method", "must be 'auto', 'tree' or 'dense'", self.method)
        for name in ("max_samples", "max_queries"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or value < 1:
                raise bad_field(name, "must be a positive integer", value)

    def _check_fitted(self) -> None:
        if not hasattr(self, "weights_"):
            raise NotFittedError("SE3Density is not fitted: call fit(positions, quaternions)")

    # --------------------------------------------------------------- evaluation
    def evaluate(self, positions: ArrayLike, quaternions: ArrayLike) -> NDArray[np.float64]:
        """d(x) of eq. 1 for m query poses (positions mm (m, 3), quaternions (m, 4))."""
        self._check_fitted()
        x = quat.as_positions(positions, "positions")
        q = quat.as_quaternions(quaternions, "quaternions")
        if q.shape[0] != x.shape[0]:
            raise bad_field("quaternions", f"needs {x.shape[0]} rows like positions", q)
        if x.shape[0] > self.max_queries:
            raise bad_field("positions", f"more than max_queries={self.max_queries}", x)
        if x.shape[0] == 0:
            return np.zeros(0)
        method = self.method
        if method == "auto":
            method = "dense" if x.shape[0] * self.n_particles_ <= 1 << 17 else "tree"
        if method == "dense":
            return self._evaluate_dense(x, q)
        return self._evaluate_tree(x, q)

    def score_samples(self, positions: ArrayLike, quaternions: ArrayLike) -> NDArray[np.float64]:
        """log d(x) (scikit-learn's KernelDensity name); -inf where d is exactly zero."""
        with np.errstate(divide="ignore"):
            return np.log(self.evaluate(positions, quaternions))

    def _evaluate_dense(self, x: NDArray, q: NDArray) -> NDArray[np.float64]:
        """All pairs, blockwise; exact up to the far antipodal half dropped for kappa > 40."""
        k = self.kappa_
        inv2s2 = 0.5 / self.sigma_t_mm**2
        centre = self.positions_.mean(axis=0)
        P = self.positions_ - centre
        X = x - centre
        log_w = self._log_weights()
        p_term = log_w - inv2s2 * np.einsum("ij,ij->i", P, P) - k
        x_term = -inv2s2 * np.einsum("ij,ij->i", X, X)
        Pt = (2.0 * inv2s2) * P.T
        Qt = self.quaternions_.T
        out = np.empty(x.shape[0])
        rows = max(1, _DENSE_BLOCK // self.n_particles_)
        for a in range(0, x.shape[0], rows):
            sl = slice(a, a + rows)
            M = q[sl] @ Qt
            np.abs(M, out=M)
            E = X[sl] @ Pt
            E += x_term[sl, None]
            E += p_term
            if k <= _KAPPA_DROP_FAR_HALF:
                F = np.exp(E - k * M)
                E += k * M
                np.exp(E, out=E)
                E += F
            else:
                M *= k
                E += M
                np.exp(E, out=E)
            out[sl] = E.sum(axis=1)
        return out * _half_peak(self.sigma_t_mm, k)

    def _log_weights(self) -> NDArray[np.float64]:
        out = np.full(self.n_particles_, -np.inf)
        return np.log(self.weights_, out=out, where=self.weights_ > 0)

    def _particle_embedding(self) -> tuple[NDArray, NDArray, NDArray, cKDTree]:
        """7-D points of the kernel halves that can matter to queries on one hemisphere.

        Queries and particles are put on the hemisphere q.a >= 0, with a the principal axis
        of the particles' q q^T (fewest particles near that hemisphere's equator); only
        particles within c / sqrt(kappa) of the equator need their mirrored half -mu.
        """
        if self._embedding is None:
            sk = math.sqrt(self.kappa_)
            q = self.quaternions_
            axis = np.linalg.eigh(q.T @ (q * self.weights_[:, None]))[1][:, 3]
            q = np.where((q @ axis)[:, None] < 0.0, -q, q)
            mirror = np.flatnonzero(q @ axis < self.truncation_sigmas / sk)
            owner = np.concatenate([np.arange(self.n_particles_), mirror])
            qq = np.concatenate([q, -q[mirror]])
            emb = np.hstack([self.positions_[owner] / self.sigma_t_mm, sk * qq])
            self._embedding = (emb, owner, axis, _tree(emb))
        return self._embedding

    def _evaluate_tree(self, x: NDArray, q: NDArray) -> NDArray[np.float64]:
        """Radius search in the 7-D embedding; error below ``truncation_bound_``."""
        _, owner, axis, tree = self._particle_embedding()
        log_w_half = self._log_weights()[owner]
        sk = math.sqrt(self.kappa_)
        out = np.zeros(x.shape[0])
        c = self.truncation_sigmas
        for a in range(0, x.shape[0], _TREE_QUERY_CHUNK):
            qa = q[a : a + _TREE_QUERY_CHUNK]
            qa = np.where((qa @ axis)[:, None] < 0.0, -qa, qa)
            ex = np.hstack([x[a : a + _TREE_QUERY_CHUNK] / self.sigma_t_mm, sk * qa])
            # dual-tree search; returns the pair distances, no gathers needed afterwards
            pairs = _tree(ex).sparse_distance_matrix(tree, c, output_type="ndarray")
            if pairs.size == 0:
                continue
            val = np.exp(log_w_half[pairs["j"]] - 0.5 * pairs["v"] ** 2)
            out[a : a + ex.shape[0]] = np.bincount(pairs["i"], weights=val, minlength=ex.shape[0])
        return out * _half_peak(self.sigma_t_mm, self.kappa_)

    # ----------------------------------------------------------------- sampling
    def sample(
        self, n: int, *, rng: np.random.Generator, selection: str = "alias"
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """n grasps from d (section 3.1): particle by weight, then Gaussian and vMF noise.

        selection: "alias" draws particles i.i.d. by weight in random order (Walker alias
        table); "systematic" uses systematic resampling (lower variance; the output is grouped
        by particle). Quaternions are returned with a random sign (antipodal kernel) and are
        unit to float32 precision (| |q| - 1 | < 1e-6; the noise is drawn in float32 for speed).
        At most ``max_samples`` per call.
        """
        self._check_fitted()
        n = self._check_count(n)
        if selection not in ("alias", "systematic"):
            raise bad_field("selection", "must be 'alias' or 'systematic'", selection)
        if not isinstance(rng, np.random.Generator):
            raise bad_field("rng", "must be a numpy.random.Generator", rng)
        positions = np.empty((n, 3))
        quaternions = np.empty((n, 4))
        if selection == "systematic":
            # points (k + u) / n, k = 0..n-1; particle i takes those in [W_{i-1}, W_i)
            edges = np.clip(np.ceil(np.cumsum(self.weights_) * n - rng.random()), 0, n)
            edges[-1] = n
            counts = np.diff(np.concatenate([[0.0], edges])).astype(np.intp)
            all_idx = np.repeat(np.arange(self.n_particles_), counts)
        for a in range(0, n, _SAMPLE_CHUNK):
            m = min(_SAMPLE_CHUNK, n - a)
            draw = all_idx[a : a + m].copy() if selection == "systematic" else None
            idx = self._alias_draw(m, rng) if draw is None else draw
            out_p = positions[a : a + m]
            np.take(self.positions_, idx, axis=0, out=out_p)
            noise = rng.standard_normal((m, 3), dtype=np.float32)
            noise *= np.float32(self.sigma_t_mm)
            out_p += noise
            local = _local_vmf(m, self.kappa_, rng)
            # the antipodal sign flip is folded into the gather from the table of +-mu
            idx += (rng.random(m, dtype=np.float32) < 0.5) * self.n_particles_
            _mu_times_local(self._signed_quaternions(), idx, local, quaternions[a : a + m])
        return positions, quaternions

    def sample_sorted(
        self, n: int, *, rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """n samples sorted by decreasing density, with their densities (section 5.2 usage)."""
        p, q = self.sample(n, rng=rng)
        d = self.evaluate(p, q)
        order = np.argsort(-d, kind="stable")
        return p[order], q[order], d[order]

    def _check_count(self, n: object) -> int:
        if isinstance(n, bool) or not isinstance(n, int | np.integer):
            raise bad_field("n", "must be an integer", n)
        if n < 0 or n > self.max_samples:
            raise bad_field("n", f"must be in [0, max_samples={self.max_samples}]", n)
        return int(n)

    def _signed_quaternions(self) -> NDArray[np.float64]:
        if self._signed is None:
            self._signed = np.ascontiguousarray(
                np.concatenate([self.quaternions_, -self.quaternions_]).T, dtype=np.float32
            )
        return self._signed

    def _alias_draw(self, m: int, rng: np.random.Generator) -> NDArray[np.intp]:
        if self._alias is None:
            self._alias = _alias_table(self.weights_.copy())
        prob, alias = self._alias
        u = rng.random(m) * self.n_particles_
        k = u.astype(np.intp)
        np.minimum(k, self.n_particles_ - 1, out=k)
        return np.where(u - k < prob[k], k, alias[k])

    # ------------------------------------------------------------ align, io
    def aligned(self, T_world_object: ArrayLike) -> SE3Density:
        """The density moved by T_world_object (4x4, translation in mm): a new fitted model."""
        self._check_fitted()
        T = quat.as_transform(T_world_object, "T_world_object")
        p = self.positions_ @ T[:3, :3].T + T[:3, 3]
        q = quat.multiply(quat.from_matrix(T[:3, :3])[None, :], self.quaternions_)
        return SE3Density(**self.get_params()).fit(p, q, self.weights_)

    def save(self, path: str | Path) -> None:
        """Write particles, weights and parameters to an npz file (no pickle), atomically: a
        temporary file beside it, synced, renamed over `path`, the folder synced, so a reader
        (or a crash) finds the old density or the new one, never part of one. As np.savez,
        ".npz" is appended to a path without it."""
        self._check_fitted()
        target = Path(path)
        if target.suffix != NPZ_SUFFIX:
            target = target.with_name(target.name + NPZ_SUFFIX)
        fd, staging = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.",
                                       suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as handle:
                self._write_npz(handle)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(staging, target)
        except BaseException:
            Path(staging).unlink(missing_ok=True)
            raise
        folder = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)

    def _write_npz(self, handle: BinaryIO) -> None:
        np.savez(
            handle,
            format_version=FORMAT_VERSION,
            positions_mm=self.positions_,
            quaternions_xyzw=self.quaternions_,
            weights=self.weights_,
            sigma_t_mm=self.sigma_t_mm,
            sigma_r_rad=self.sigma_r_rad,
            truncation_sigmas=self.truncation_sigmas,
            method=self.method,
            max_samples=self.max_samples,
            max_queries=self.max_queries,
        )

    @classmethod
    def load(cls, path: str | Path) -> SE3Density:
        """Read a density written by ``save``."""
        with np.load(path, allow_pickle=False) as f:
            if int(f["format_version"]) != FORMAT_VERSION:
                raise bad_field("path", "unsupported format_version", int(f["format_version"]))
            model = cls(
                sigma_t_mm=float(f["sigma_t_mm"]),
                sigma_r_rad=float(f["sigma_r_rad"]),
                truncation_sigmas=float(f["truncation_sigmas"]),
                method=str(f["method"]),
                max_samples=int(f["max_samples"]),
                max_queries=int(f["max_queries"]),
            )
            return model.fit(f["positions_mm"], f["quaternions_xyzw"], f["weights"])
