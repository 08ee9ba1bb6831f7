"""Pose-estimate audit of the grasp-and-drop cell's objects (paper 001; docs/grasp_drop.md).

Drops each object on the cell's bare floor as the runner's respawn does (random orientation,
from half the drop height, a random point near the workspace centre, `settle_s` of physics),
captures the four-view fused cloud, crops it to the runner's workspace box and estimates the
pose with the pose estimator's core (`regrasp_cell.perception.PoseEstimator`) for several
estimator settings, on the same clouds. Errors against the simulator's pose: position (mm) and
rotation (deg), also modulo the object's rotational symmetry (the basket is symmetric under a
half turn about its z axis). Ours: the grasp_drop cell's settings now; anchor: its settings
before (the fitness scored against a 3000-point model cloud, one ICP hypothesis).

Run: .venv/bin/python bench/grasp_drop_pose_audit.py [--quick] [--drops N] [--objects pan basket]
Prints a Markdown table (median / 90th percentile per object and setting) and one JSON line
per object: {"figure": "grasp_drop median rotation error <object>", "ours", "anchor", ...}.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import yaml  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from grasp_density import grasp_drop as gd  # noqa: E402
from regrasp_cell.perception.cloud import Box  # noqa: E402
from regrasp_cell.perception.estimator import PoseEstimator, PoseEstimatorConfig  # noqa: E402
from regrasp_cell.perception.model import ObjectModel  # noqa: E402
from regrasp_cell.perception.symmetry import SymmetryGroup, rotation_angle_rad  # noqa: E402
from regrasp_cell.sim.cell import build_cell  # noqa: E402
from regrasp_cell.sim.objects import model_points  # noqa: E402
from regrasp_cell.sim.scene import scene_config_from_dict  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SYMMETRY = {"basket": SymmetryGroup.cyclic(2, "z")}
"""Rotations that leave the simulated object unchanged (for the symmetric error only)."""


def cell_settings() -> tuple[dict, dict]:
    """The grasp_drop cell's runner and pose-estimator parameters (perception + grasp_drop)."""
    estimator: dict = {}
    for name in ("perception.yaml", "grasp_drop.yaml"):
        data = yaml.safe_load((REPO / "config" / name).read_text())
        estimator.update(data.get("pose_estimator", {}).get("ros__parameters", {}))
    runner = yaml.safe_load((REPO / "config" / "grasp_drop.yaml").read_text())
    return runner["grasp_drop_runner"]["ros__parameters"], estimator


def variants(estimator: dict) -> dict[str, PoseEstimatorConfig]:
    """Estimator settings to compare, all from the cell's parameters."""
    base = PoseEstimatorConfig(fitness_threshold=0.0, seed=int(estimator.get("seed", 0)))
    cell = replace(base, model_max_points=int(estimator.get("model_max_points",
                                                             base.model_max_points)))
    return {
        "before: fitness model 3000 pts": base,
        "3000 pts, 4 ICP hypotheses": replace(base, global_top_k=4),
        f"cell now: fitness model {cell.model_max_points} pts": cell,
    }


def drops(name: str, n: int, seed: int, runner: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """(fused cloud cropped to the workspace, T_world_true) of n seeded drops of `name`."""
    scene = scene_config_from_dict({"platform": None, "cubes": {"count": 0},
                                    "with_robot": False})
    out = []
    with build_cell(scene, seed=seed) as cell:
        world = cell.world
        lo, hi = np.array(runner["workspace_min_m"]), np.array(runner["workspace_max_m"])
        for k in range(n):
            rng = np.random.default_rng(seed + k)
            cell.rerandomize(seed + k)
            T = gd.drop_pose(rng, runner["workspace_centre_xy_m"], runner["drop_spread_m"],
                             runner["drop_height_m"] * 0.5)
            q = Rotation.random(random_state=int(rng.integers(2**31))).as_quat()
            body = world.spawn(name, T[:3, 3], q)
            cell.physics.step_for(runner["settle_s"])
            p, q = world.pose(body)
            T_true = np.eye(4)
            T_true[:3, :3] = Rotation.from_quat(q).as_matrix()
            T_true[:3, 3] = p
            cloud = cell.cameras.fused_cloud().astype(float)
            out.append((cloud[np.all((cloud >= lo) & (cloud <= hi), axis=1)], T_true))
            world.remove(body)
    return out


def errors(T: np.ndarray | None, T_true: np.ndarray, name: str) -> tuple[float, float, float]:
    """Position error mm, rotation error deg, rotation error deg modulo the symmetry."""
    if T is None:
        return float("inf"), 180.0, 180.0
    mm = 1000.0 * float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))
    deg = float(np.degrees(rotation_angle_rad(T[:3, :3], T_true[:3, :3])))
    sym = float(np.degrees(rotation_angle_rad(T[:3, :3], T_true[:3, :3],
                                              SYMMETRY.get(name, SymmetryGroup.none()))))
    return mm, deg, sym


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 drops per object")
    parser.add_argument("--drops", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", nargs="+", default=["pan", "basket", "knife"])
    args = parser.parse_args()
    n = 4 if args.quick else args.drops
    runner, estimator = cell_settings()
    configs = variants(estimator)
    threshold = float(estimator.get("fitness_threshold", 0.6))
    print(f"| object | setting | median mm | median deg | median deg mod sym | p90 deg mod sym "
          f"| fitness median | accepted (>= {threshold}) | s per estimate |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    figures = []
    for name in args.objects:
        scans = drops(name, n, args.seed, runner)
        pts, nrm = model_points(name, int(estimator.get("model_points", 4000)),
                                np.random.default_rng(int(estimator.get("seed", 0))))
        model = ObjectModel(pts, nrm, name=name)
        lo, hi = runner["workspace_min_m"], runner["workspace_max_m"]
        crop = Box.from_bounds(np.array(lo), np.array(hi))
        medians = {}
        for label, config in configs.items():
            est = PoseEstimator(config=config).fit(model)
            rows, fits, seconds = [], [], []
            for cloud, T_true in scans:
                start = time.process_time()
                result = est.estimate(cloud, crop_box=crop)
                seconds.append(time.process_time() - start)
                rows.append(errors(result.T_world_object, T_true, name))
                fits.append(result.fitness)
                print(f"  {name} {label}: {rows[-1][0]:.1f} mm {rows[-1][2]:.1f} deg "
                      f"fitness {result.fitness:.2f}", file=sys.stderr)
            e = np.array(rows)
            medians[label] = float(np.median(e[:, 2]))
            print(f"| {name} | {label} | {np.median(e[:, 0]):.1f} | {np.median(e[:, 1]):.1f} | "
                  f"{np.median(e[:, 2]):.1f} | {np.percentile(e[:, 2], 90):.1f} | "
                  f"{np.median(fits):.2f} | {int(np.sum(np.array(fits) >= threshold))}/{n} | "
                  f"{np.median(seconds):.2f} |", flush=True)
        labels = list(configs)
        ours, anchor = medians[labels[-1]], medians[labels[0]]  # the cell now, before
        figures.append({"figure": f"grasp_drop median rotation error {name}", "ours": ours,
                        "anchor": anchor, "unit": "deg",
                        "ratio": anchor / ours if ours > 0 else None})
    for figure in figures:
        print(json.dumps(figure))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
