"""Benchmark: MVBB decomposition and box-grasp planning time at about 5,000 points (paper 002).

Ours: box_grasping.mvbb.decompose (hull-flush boxes on directional extremes, O(n log n) cut
sweep) and box_grasping.planner.plan_grasp (k-d-tree collision counting, expert tree
trained on the synthetic protocol).  Anchor: the naive decomposition - Open3D's minimal oriented
bounding box on the raw points at every split and a brute-force cut search that recomputes both
sub-rectangles for every cut - followed by the same selection with brute-force point counting.
Shapes are procedural (mug = cylinder + torus handle, L-shape, drill-like), on a table cloud,
at random position and yaw.  Timings are process CPU time (time.process_time) with BLAS/OpenMP
pools pinned to 1 thread, i.e. single-thread cost, which stays meaningful on a shared machine
where wall-clock time depends on the other jobs; medians over the scenes.

Run: .venv/bin/python bench/box_planner.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import open3d as o3d
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from box_grasping import planner as bp
from box_grasping.demonstrations import synthetic_demonstrations
from box_grasping.expert_tree import ExpertTree, holdout_mse
from box_grasping.mvbb import Box, Cut, decompose, fit_box
from regrasp_cell.geometry import count_points_in_hand


def _box_surface(n: int, ext, rng: np.random.Generator, center=(0.0, 0.0, 0.0)) -> np.ndarray:
    ext = np.asarray(ext, dtype=float)
    areas = np.repeat([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]], 2)
    face = rng.choice(6, n, p=areas / areas.sum())
    p = rng.uniform(-0.5, 0.5, (n, 3)) * ext
    axis = face // 2
    p[np.arange(n), axis] = np.where(face % 2 == 0, -0.5, 0.5) * ext[axis]
    return p + np.asarray(center)


def _cylinder(n: int, r: float, h: float, rng: np.random.Generator) -> np.ndarray:
    th, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, h, n)
    return np.c_[r * np.cos(th), r * np.sin(th), z]


def mug(n: int, rng: np.random.Generator) -> np.ndarray:
    nb = int(0.8 * n)
    body = _cylinder(nb, 0.04, 0.1, rng)
    handle = np.zeros((0, 3))
    while len(handle) < n - nb:
        u, v = rng.uniform(0, 2 * np.pi, (2, 4 * n))
        rr = 0.035 + 0.008 * np.cos(v)
        p = np.c_[0.045 + rr * np.cos(u), 0.008 * np.sin(v), 0.05 + rr * np.sin(u)]
        handle = np.vstack([handle, p[p[:, 0] > 0.04]])
    return np.vstack([body, handle[: n - nb]])


def l_shape(n: int, rng: np.random.Generator) -> np.ndarray:
    a = _box_surface(int(0.6 * n), [0.12, 0.04, 0.04], rng, (0.0, 0.0, 0.02))
    b = _box_surface(n - int(0.6 * n), [0.04, 0.04, 0.08], rng, (0.04, 0.0, 0.08))
    return np.vstack([a, b])


def drill(n: int, rng: np.random.Generator) -> np.ndarray:
    nb, nh = int(0.45 * n), int(0.3 * n)
    body = _cylinder(nb, 0.03, 0.18, rng)[:, [2, 0, 1]] + [-0.07, 0.0, 0.17]
    handle = _box_surface(nh, [0.04, 0.03, 0.1], rng, (0.0, 0.0, 0.09))
    battery = _box_surface(n - nb - nh, [0.08, 0.07, 0.04], rng, (0.0, 0.0, 0.02))
    return np.vstack([body, handle, battery])


SHAPES = {"mug": mug, "l_shape": l_shape, "drill": drill}


def scene(name: str, rng: np.random.Generator, n: int = 5000):
    pts = SHAPES[name](n, rng)
    yaw = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    offset = np.array([rng.uniform(0.4, 0.6), rng.uniform(-0.15, 0.15), 0.0])
    pts = pts @ Rz.T + offset + rng.normal(0.0, 5e-4, pts.shape)
    g = np.arange(-0.25, 0.25, 0.003)
    tx, ty = np.meshgrid(g + offset[0], g + offset[1])
    table = np.c_[tx.ravel(), ty.ravel(), np.full(tx.size, -0.002)]
    return pts, table


def naive_fit(points: np.ndarray) -> Box:
    """Open3D's minimal oriented box on the raw points (PCA box when qhull fails)."""
    try:
        obb = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)) \
            .get_minimal_oriented_bounding_box(robust=False)
    except RuntimeError:
        return fit_box(points, method="pca")
    R, ext = np.asarray(obb.R), np.maximum(np.asarray(obb.extent), 1e-3)
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or not np.isfinite(ext).all():
        return fit_box(points, method="pca")  # Open3D warns "Invalid oriented bounding box"
    order = np.argsort(-ext)
    R = R[:, order]
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    return Box(np.asarray(obb.center), R, ext[order], len(points), "open3d_raw")


def naive_cut(local: np.ndarray, min_points: int = 1, chunk: int = 256) -> Cut | None:
    """Brute-force cut search: both sub-rectangles recomputed from scratch for every cut."""
    n = len(local)
    best = None
    for k in range(3):
        order = np.argsort(local[:, k], kind="stable")
        xs = local[order, k]
        for m in range(3):
            if m == k:
                continue
            ys = local[order, m]
            face = (xs[-1] - xs[0]) * (ys.max() - ys.min())
            if face <= 0:
                continue
            for start in range(0, n - 1, chunk):
                i = np.arange(start, min(start + chunk, n - 1))
                left = np.arange(n)[None, :] <= i[:, None]
                lx = np.where(left, xs, np.inf).min(1), np.where(left, xs, -np.inf).max(1)
                ly = np.where(left, ys, np.inf).min(1), np.where(left, ys, -np.inf).max(1)
                rx = np.where(~left, xs, np.inf).min(1), np.where(~left, xs, -np.inf).max(1)
                ry = np.where(~left, ys, np.inf).min(1), np.where(~left, ys, -np.inf).max(1)
                area = (lx[1] - lx[0]) * (ly[1] - ly[0]) + (rx[1] - rx[0]) * (ry[1] - ry[0])
                ok = (i + 1 >= min_points) & (n - i - 1 >= min_points) & (xs[i + 1] > xs[i])
                ratio = np.where(ok, area / face, np.inf)
                j = int(np.argmin(ratio))
                if np.isfinite(ratio[j]) and (best is None or ratio[j] < best.ratio):
                    best = Cut(k, float(0.5 * (xs[i[j]] + xs[i[j] + 1])), float(ratio[j]),
                               3 - k - m, int(i[j] + 1))
    return best


class _BruteChecker:
    def __init__(self, points, hand):
        self.points, self.hand = points, hand

    def count(self, T, cap=None):
        return count_points_in_hand(self.points, T, self.hand)


_REAL_CHECKER = bp.HandCollisionChecker


def _naive_decompose(points, **kw):
    return decompose(points, fit=naive_fit, cut_search=naive_cut, **kw)


def reach(poses: np.ndarray) -> np.ndarray:
    """Stand-in for the reachability service: TCP within 0.85 m of a base at the origin."""
    return np.linalg.norm(poses[:, :3, 3], axis=1) < 0.85


def _median_ms(samples: list[float]) -> float:
    return float(np.median(samples) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one scene per shape (under a minute)")
    args = ap.parse_args()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # keep stdout to JSON
    reps = 1 if args.quick else 3
    rng = np.random.default_rng(0)
    demos = synthetic_demonstrations(np.random.default_rng(1))
    tree = ExpertTree().fit_demonstrations(demos)
    mse = holdout_mse(demos, seed=0)
    ours_dec, ours_plan, naive_dec, naive_plan, vol_ours, vol_naive = [], [], [], [], [], []
    n_boxes = {}
    with threadpool_limits(1):
        decompose(mug(5000, rng))  # warm-up (imports, first-call costs)
        for name in SHAPES:
            for _ in range(reps):
                pts, table = scene(name, rng)
                t = time.process_time()
                boxes = decompose(pts)
                ours_dec.append(time.process_time() - t)
                t = time.process_time()
                r = bp.plan_grasp(pts, table, reach, predictor=tree)
                ours_plan.append(time.process_time() - t)
                t = time.process_time()
                nboxes = decompose(pts, fit=naive_fit, cut_search=naive_cut)
                naive_dec.append(time.process_time() - t)
                t = time.process_time()
                bp.HandCollisionChecker, bp.decompose = _BruteChecker, _naive_decompose
                try:
                    rn = bp.plan_grasp(pts, table, reach, predictor=tree)
                finally:
                    bp.HandCollisionChecker, bp.decompose = _REAL_CHECKER, decompose
                naive_plan.append(time.process_time() - t)
                vol_ours.append(sum(b.volume for b in boxes))
                vol_naive.append(sum(b.volume for b in nboxes))
                n_boxes.setdefault(name, []).append((len(boxes), len(nboxes), r.ok, rn.ok))
    print(f"# boxes (ours, naive, ours ok, naive ok) per scene: {n_boxes}", file=sys.stderr)
    print(f"# expert tree hold-out: {mse}", file=sys.stderr)
    figures = [
        ("decompose_ms_5k_points", _median_ms(ours_dec), _median_ms(naive_dec), "ms", "cost"),
        ("plan_ms_5k_points", _median_ms(ours_plan), _median_ms(naive_plan), "ms", "cost"),
        ("boxes_total_volume_cm3", float(np.median(vol_ours) * 1e6),
         float(np.median(vol_naive) * 1e6), "cm3", "cost"),
        ("expert_tree_holdout_mse_6d_synthetic", mse["mse_6d"], mse["baseline_mse_6d"], "mm2|rad2",
         "cost"),
    ]
    for fig, ours, anchor, unit, _ in figures:
        ratio = anchor / ours if ours > 0 else None
        print(json.dumps({"figure": fig, "ours": round(ours, 4), "anchor": round(anchor, 4),
                          "unit": unit, "ratio": None if ratio is None else round(ratio, 3)}))


if __name__ == "__main__":
    main()
