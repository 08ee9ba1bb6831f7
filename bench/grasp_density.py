"""Benchmark of the SE(3) grasp density library against the fastest general tools a user would
pick for the same job.

Figures (paper 001 / issue 5 targets):
- samples_per_s: grasps drawn per second from a 1000-particle density (target >= 5e6);
  anchor: scipy.stats.vonmises_fisher + multivariate_normal, one call per particle group
  (scipy's vMF takes one mean direction per call), with the antipodal sign flip.
- eval_10k_x_1k_ms: d(x) of 10,000 query poses against 1,000 particles (target < 20 ms) by
  the library's default (``method="auto"``: the 7-D kd-tree); two anchors, each its own line:
  - eval_10k_x_1k_ms_vs_dense: the library's own vectorised all-pairs path
    (``method="dense"``, blockwise matrix products, exact);
  - eval_10k_x_1k_ms_vs_position_kdtree: what a user would write with scipy's cKDTree (as
    Nuklei does): a dual-tree radius search on positions alone at ``truncation_sigmas``
    position sigmas, then the full kernel (Gaussian times antipodal vMF) on every pair found;
    its truncation error is below ours (orientations are not pruned).
  The per-particle loop of scipy vMF and Gaussian pdfs is kept only as the correctness
  reference (max |ours - reference|, printed), not timed as an anchor.
- eval_10k_x_100k_ms_vs_dense (issue 21): the same with a 100 000-particle initial density of
  the same box (as set_density builds it), against the dense path; the process's peak RSS is
  printed.

The density is the initial density of a 120 x 80 x 50 mm box from its edge cues (particles
along the 12 edges, the third orientation angle uniform); the queries are samples of it,
as in the best-achievable-grasp usage (draw, then rank by density). Single-threaded; times
are process CPU times (best of several runs for ours, one run for the slow anchor).

Run: .venv/bin/python bench/grasp_density.py [--quick]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scipy.spatial import cKDTree

from grasp_density import visual_cues
from grasp_density.se3_density import SE3Density, antipodal_vmf_pdf, gaussian_pdf


def box_cloud(rng: np.random.Generator, size=(120.0, 80.0, 50.0), spacing=2.0):
    size = np.asarray(size)
    pts, nrm = [], []
    for ax in range(3):
        for sgn in (-1.0, 1.0):
            o = [k for k in range(3) if k != ax]
            m = int(size[o[0]] * size[o[1]] / spacing**2)
            p = np.zeros((m, 3))
            p[:, o] = (rng.random((m, 2)) - 0.5) * size[o]
            p[:, ax] = sgn * size[ax] / 2
            n = np.zeros((m, 3))
            n[:, ax] = sgn
            pts.append(p)
            nrm.append(n)
    p = np.vstack(pts)
    return p + 0.2 * rng.standard_normal(p.shape), np.vstack(nrm)


FLEET_PARTICLES = 100_000
"""Issue 21: a density of this many particles (from the same box's edge cues) is evaluated too."""


def peak_rss_mb() -> float:
    """The process's peak resident memory (VmHWM), MB."""
    line = next(x for x in Path("/proc/self/status").read_text().splitlines()
                if x.startswith("VmHWM"))
    return float(line.split()[1]) / 1024.0


def best_time(fn, repeats: int) -> float:
    """Best CPU time of the process (single-threaded: the cost of one core, robust to the
    other processes sharing the machine)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def scipy_evaluate(d: SE3Density, x: np.ndarray, q: np.ndarray) -> np.ndarray:
    out = np.zeros(x.shape[0])
    cov = d.sigma_t_mm**2 * np.eye(3)
    for mu_t, mu_q, w in zip(d.positions_, d.quaternions_, d.weights_, strict=True):
        vmf = stats.vonmises_fisher(mu_q, d.kappa_)
        out += w * stats.multivariate_normal(mu_t, cov).pdf(x) * 0.5 * (vmf.pdf(q) + vmf.pdf(-q))
    return out


def position_kdtree_evaluate(d: SE3Density, x: np.ndarray, q: np.ndarray) -> np.ndarray:
    """d(x) from a cKDTree on particle positions: pairs within ``truncation_sigmas`` sigma_t of
    a query (dual-tree search), the full SE(3) kernel on each pair."""
    radius_mm = d.truncation_sigmas * d.sigma_t_mm
    pairs = cKDTree(x).sparse_distance_matrix(cKDTree(d.positions_), radius_mm,
                                              output_type="ndarray")
    i, j = pairs["i"], pairs["j"]
    gauss = gaussian_pdf(pairs["v"][:, None], 0.0, d.sigma_t_mm)  # the search's distances
    cos = np.einsum("ij,ij->i", q[i], d.quaternions_[j])
    val = d.weights_[j] * gauss * antipodal_vmf_pdf(cos[:, None], 1.0, d.kappa_)
    return np.bincount(i, weights=val, minlength=x.shape[0])


def scipy_sample(d: SE3Density, n: int, rng: np.random.Generator):
    counts = rng.multinomial(n, d.weights_)
    pos, quat = [], []
    cov = d.sigma_t_mm**2 * np.eye(3)
    for mu_t, mu_q, c in zip(d.positions_, d.quaternions_, counts, strict=True):
        if c == 0:
            continue
        pos.append(stats.multivariate_normal(mu_t, cov).rvs(c, random_state=rng).reshape(c, 3))
        qq = stats.vonmises_fisher(mu_q, d.kappa_).rvs(c, random_state=rng).reshape(c, 4)
        qq[rng.random(c) < 0.5] *= -1.0
        quat.append(qq)
    return np.vstack(pos), np.vstack(quat)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sample counts (< 1 min)")
    args = ap.parse_args()
    rng = np.random.default_rng(2024)
    p, n = box_cloud(rng)
    d = visual_cues.initial_density(p, n, n_particles=1000, rng=rng)
    n_samples = 1_000_000 if args.quick else 5_000_000
    n_anchor_samples = 200_000 if args.quick else 1_000_000
    repeats = 3 if args.quick else 5

    with threadpool_limits(1):
        xq, qq = d.sample(10_000, rng=rng)
        d.evaluate(xq, qq)  # builds the particle embedding once, as a server would
        eval_ours = best_time(lambda: d.evaluate(xq, qq), repeats * 2)
        dense = SE3Density(**{**d.get_params(), "method": "dense"}).fit(
            d.positions_, d.quaternions_, d.weights_)
        eval_dense = best_time(lambda: dense.evaluate(xq, qq), repeats * 2)
        qn = qq / np.linalg.norm(qq, axis=1, keepdims=True)
        eval_kdtree = best_time(lambda: position_kdtree_evaluate(d, xq, qn), repeats * 2)
        ref = scipy_evaluate(d, xq, qn)
        ours = d.evaluate(xq, qq)
        diff = float(np.max(np.abs(ours - ref)))
        diff_dense = float(np.max(np.abs(dense.evaluate(xq, qq) - ref)))
        diff_kdtree = float(np.max(np.abs(position_kdtree_evaluate(d, xq, qn) - ref)))

        fleet = visual_cues.initial_density(p, n, n_particles=FLEET_PARTICLES, rng=rng)
        xf, qf = fleet.sample(10_000, rng=rng)
        fleet.evaluate(xf, qf)
        eval_fleet = best_time(lambda: fleet.evaluate(xf, qf), repeats)
        fleet_dense = SE3Density(**{**fleet.get_params(), "method": "dense"}).fit(
            fleet.positions_, fleet.quaternions_, fleet.weights_)
        eval_fleet_dense = best_time(lambda: fleet_dense.evaluate(xf, qf), 1)
        diff_fleet = float(np.max(np.abs(fleet.evaluate(xf, qf) - fleet_dense.evaluate(xf, qf))))

        d.sample(1000, rng=rng)
        samp_ours = best_time(lambda: d.sample(n_samples, rng=rng), repeats)
        t0 = time.process_time()
        scipy_sample(d, n_anchor_samples, rng)
        samp_anchor = time.process_time() - t0

    print(
        f"# eval 10k x 1k: ours {eval_ours * 1e3:.1f} ms, dense {eval_dense * 1e3:.1f} ms, "
        f"position kd-tree {eval_kdtree * 1e3:.1f} ms; max |x - per-particle scipy reference|: "
        f"ours {diff:.1e} (truncation bound {d.truncation_bound_:.1e}), dense "
        f"{diff_dense:.1e}, position kd-tree {diff_kdtree:.1e} (max d {ref.max():.1e})"
    )
    print(
        f"# eval 10k x {FLEET_PARTICLES} particles: ours {eval_fleet * 1e3:.0f} ms, dense "
        f"{eval_fleet_dense * 1e3:.0f} ms, max |ours - dense| {diff_fleet:.1e} (truncation bound "
        f"{fleet.truncation_bound_:.1e}); peak RSS {peak_rss_mb():.0f} MB"
    )
    print(
        f"# sampling: ours {n_samples} in {samp_ours:.3f} s, scipy {n_anchor_samples} in "
        f"{samp_anchor:.2f} s; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    ours_rate = n_samples / samp_ours
    anchor_rate = n_anchor_samples / samp_anchor
    lines = [
        {
            "figure": "samples_per_s",
            "ours": round(ours_rate),
            "anchor": round(anchor_rate),
            "unit": "samples/s",
            "ratio": round(ours_rate / anchor_rate, 2),
        },
        *(
            {
                "figure": f"eval_10k_x_1k_ms_vs_{name}",
                "ours": round(eval_ours * 1e3, 2),
                "anchor": round(anchor * 1e3, 2),
                "unit": "ms CPU time, single thread",
                "ratio": round(anchor / eval_ours, 2),
            }
            for name, anchor in (("dense", eval_dense), ("position_kdtree", eval_kdtree))
        ),
        {
            "figure": "eval_10k_x_100k_ms_vs_dense",
            "ours": round(eval_fleet * 1e3, 1),
            "anchor": round(eval_fleet_dense * 1e3, 1),
            "unit": "ms CPU time, single thread",
            "ratio": round(eval_fleet_dense / eval_fleet, 2),
        },
    ]
    for line in lines:
        print(json.dumps(line))


if __name__ == "__main__":
    main()
