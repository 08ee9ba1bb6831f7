"""Benchmark: cube pose estimation from a fused 4-view cloud (issue 3 perception figures).

Ours: regrasp_cell.perception.PoseEstimator (plane removal, DBSCAN, multi-start coarse ICP,
point-to-plane ICP on the cluster). Anchor: the obvious Open3D-only pipeline on the same
clouds: FPFH + RANSAC global registration of the model against the whole downsampled scene,
then point-to-plane ICP against the full-resolution scene, no cropping or segmentation.
Scans: 50 mm cube on the table at a random position and orientation, four 320x240 views at
0.7 m and 45 deg elevation, Kinect-like noise sigma 1.5 mm at 0.7 m (depth^2 growth),
1 mm quantization, 2 % dropout, grazing-angle dropout. Errors are taken modulo the cube's 24
symmetries. Latency is the single-threaded CPU time (process_time, all threads pinned to one)
of one estimate from the fused cloud, so that other jobs on a shared machine do not inflate
it; the wall-clock median and the load average go to stderr. Extra figures without an anchor:
the cube held in the hand (fingers and palm removed, 4 views at 10 deg elevation), the same
with the cameras at 45 deg elevation, where the palm shadows the cube and the estimator gets
the camera centres for its visibility-aware refinement (with its latency), and the
table case with a per-view calibration error of 1 mm / 0.1 deg (sigma per axis) on top of the noise.

Run: .venv/bin/python bench/perception.py [--quick]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from regrasp_cell.perception.cloud import finite_points  # noqa: E402
from regrasp_cell.perception.estimator import PoseEstimator  # noqa: E402
from regrasp_cell.perception.model import ObjectModel  # noqa: E402
from regrasp_cell.perception.symmetry import SymmetryGroup, rotation_angle_rad  # noqa: E402
from regrasp_cell.perception.synthetic import (  # noqa: E402
    DepthNoise,
    cube_in_hand_scan,
    cube_on_table_scan,
)

reg = o3d.pipelines.registration
CUBE = SymmetryGroup.cube()


def anchor_estimate(cloud: np.ndarray, model: ObjectModel, voxel: float = 0.004) -> np.ndarray:
    """Open3D done the obvious way: FPFH + RANSAC on the whole scene, ICP at full resolution."""
    scene = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(finite_points(cloud)))
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(model.points))
    src.normals = o3d.utility.Vector3dVector(model.normals)
    src_d = src.voxel_down_sample(voxel)
    scn_d = scene.voxel_down_sample(voxel)
    scn_d.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    feat = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    f_src = reg.compute_fpfh_feature(src_d, feat)
    f_scn = reg.compute_fpfh_feature(scn_d, feat)
    dist = 1.5 * voxel
    ransac = reg.registration_ransac_based_on_feature_matching(
        src_d, scn_d, f_src, f_scn, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(100000, 0.999))
    scene.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    icp = reg.registration_icp(src, scene, 2 * voxel, ransac.transformation,
                               reg.TransformationEstimationPointToPlane())
    return np.asarray(icp.transformation)


def errors(T_est: np.ndarray | None, T_true: np.ndarray) -> tuple[float, float]:
    if T_est is None:
        return float("inf"), float("inf")
    mm = 1e3 * float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    return mm, float(np.rad2deg(rotation_angle_rad(T_est[:3, :3], T_true[:3, :3], CUBE)))


def figure(name: str, ours: float, anchor: float | None, unit: str) -> str:
    ratio = None if anchor is None or ours == 0 else anchor / ours
    return json.dumps({"figure": name, "ours": round(ours, 4),
                       "anchor": None if anchor is None else round(anchor, 4), "unit": unit,
                       "ratio": None if ratio is None else round(ratio, 3)})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few trials, under a minute")
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args()
    n_ours, n_anchor, n_hand = (20, 1, 5) if args.quick else (100, 10, 30)
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    rng = np.random.default_rng(args.seed)
    model = ObjectModel.cube(0.05)
    est = PoseEstimator().fit(model)
    scans = [cube_on_table_scan(rng) for _ in range(n_ours)]
    hand = [cube_in_hand_scan(rng) for _ in range(n_hand)]
    hand45 = [cube_in_hand_scan(rng, elevation_deg=45.0) for _ in range(n_hand)]
    calib = [cube_on_table_scan(rng, noise=DepthNoise(extrinsic_sigma_m=0.001,
                                                      extrinsic_sigma_deg=0.1))
             for _ in range(n_hand)]
    res: dict[str, list] = {"ours": [], "anchor": [], "t_ours": [], "t_anchor": [], "hand": [],
                            "wall": [], "calib": [], "hand45": [], "t_hand45": []}
    fails = 0
    with threadpool_limits(1):
        est.estimate(scans[0].points)  # warm-up (imports, allocations)
        for s in scans:
            t0, c0 = time.perf_counter(), time.process_time()
            r = est.estimate(s.points)
            res["t_ours"].append(time.process_time() - c0)
            res["wall"].append(time.perf_counter() - t0)
            fails += not r.ok
            res["ours"].append(errors(r.T_world_object, s.T_world_object))
        for s in scans[:n_anchor]:
            o3d.utility.random.seed(args.seed)
            c0 = time.process_time()
            T = anchor_estimate(s.points, model)
            res["t_anchor"].append(time.process_time() - c0)
            res["anchor"].append(errors(T, s.T_world_object))
        for s in hand:
            r = est.estimate(s.points, remove=s.finger_boxes, reference=s.T_world_hand)
            res["hand"].append(errors(r.T_world_object, s.T_world_object))
        for s in hand45:
            views = np.array([T[:3, 3] for T in s.camera_poses])
            c0 = time.process_time()
            r = est.estimate(s.points, remove=s.finger_boxes, reference=s.T_world_hand,
                             viewpoints=views)
            res["t_hand45"].append(time.process_time() - c0)
            res["hand45"].append(errors(r.T_world_object, s.T_world_object))
        for s in calib:
            r = est.estimate(s.points)
            res["calib"].append(errors(r.T_world_object, s.T_world_object))
    ours, anc, hnd, cal, h45 = (np.array(res[k])
                                for k in ("ours", "anchor", "hand", "calib", "hand45"))
    print(f"# ours: {n_ours} table scans, {fails} failures; anchor: {n_anchor} scans; "
          f"in hand: {n_hand} scans", file=sys.stderr)
    print(f"# anchor errors mm: {np.round(anc[:, 0], 2).tolist()}", file=sys.stderr)
    print(f"# ours wall-clock median {1e3 * np.median(res['wall']):.1f} ms, CPU "
          f"{1e3 * np.median(res['t_ours']):.1f} ms; load average {os.getloadavg()[0]:.2f}",
          file=sys.stderr)
    print(figure("pose_error_median_mm", np.median(ours[:, 0]), np.median(anc[:, 0]), "mm"))
    print(figure("pose_error_median_deg", np.median(ours[:, 1]), np.median(anc[:, 1]), "deg"))
    print(figure("pose_error_p95_mm", np.percentile(ours[:, 0], 95),
                 np.percentile(anc[:, 0], 95), "mm"))
    print(figure("pose_latency_ms", 1e3 * np.median(res["t_ours"]),
                 1e3 * np.median(res["t_anchor"]), "ms"))
    print(figure("pose_error_in_hand_median_mm", np.median(hnd[:, 0]), None, "mm"))
    print(figure("pose_error_in_hand_p95_mm", np.percentile(hnd[:, 0], 95), None, "mm"))
    print(figure("pose_error_in_hand_top_views_median_mm", np.median(h45[:, 0]), None, "mm"))
    print(figure("pose_error_in_hand_top_views_p95_mm", np.percentile(h45[:, 0], 95), None,
                 "mm"))
    print(figure("pose_latency_in_hand_visibility_ms", 1e3 * np.median(res["t_hand45"]), None,
                 "ms"))
    print(figure("pose_error_calib_median_mm", np.median(cal[:, 0]), None, "mm"))
    print(figure("pose_error_calib_p95_mm", np.percentile(cal[:, 0], 95), None, "mm"))


if __name__ == "__main__":
    main()
