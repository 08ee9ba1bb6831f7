"""Simulated cell costs: physics steps per second holding a cube, and one set of camera images.

Run as ``.venv/bin/python bench/sim.py [--quick]``. Single-threaded (OMP/BLAS pinned to 1 thread,
Open3D ray casting with one thread). Figures:

- ``physics_steps_per_s``: a Panda holding the 50 mm cube 15 cm above the table, stepped
  through ``Physics.step`` (arm and gripper hooks active); anchor: the raw
  ``pybullet.stepSimulation`` loop on the same world without hooks.
- ``camera_set_ms``: one set of the cell's 4 depth views (320 x 240, ray cast with noise and
  organized world-frame clouds); anchor: pybullet ER_TINY_RENDERER depth + segmentation for
  the same 4 views.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import pybullet as p
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from regrasp_cell.sim.cell import SimCell, build_cell
from regrasp_cell.sim.scene import SceneConfig


def holding_world() -> SimCell:
    w = build_cell(SceneConfig(), seed=0)
    arm, hand = w.arm, w.gripper
    c, _ = w.world.pose("cube_0")
    for target, speed in ((c + np.array([0, 0, 0.10]), 0.4), (c + np.array([0, 0, 0.004]), 0.15)):
        if not arm.execute(arm.move_to_pose(target, speed=speed)).succeeded:
            raise RuntimeError("approach failed")
    hand.execute(hand.close(force_N=20.0))
    if not arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.15]), speed=0.2)).succeeded:
        raise RuntimeError("lift failed")
    w.physics.step(240)
    if not hand.object_held():
        raise RuntimeError("cube not held")
    return w


def bench_physics(w: SimCell, steps: int, repeats: int) -> tuple[float, float]:
    ours, raw = [], []
    cid = w.physics.client_id
    for _ in range(repeats):
        t = time.perf_counter()
        w.physics.step(steps)
        ours.append(steps / (time.perf_counter() - t))
        t = time.perf_counter()
        for _ in range(steps):
            p.stepSimulation(physicsClientId=cid)
        raw.append(steps / (time.perf_counter() - t))
    if not w.gripper.object_held():
        raise RuntimeError("cube dropped during the benchmark")
    return statistics.median(ours), statistics.median(raw)


def bench_cameras(w: SimCell, repeats: int) -> tuple[float, float]:
    rig = w.cameras
    rig.nthreads = 1
    cams = list(w.world.config.cameras)
    ours, tiny = [], []
    rig.capture_all()
    for _ in range(repeats):
        t = time.perf_counter()
        frames = rig.capture_all()
        ours.append((time.perf_counter() - t) * 1e3)
        if any(f is None for f in frames.values()):
            raise RuntimeError("a frame was dropped")
        t = time.perf_counter()
        for c in cams:
            view = p.computeViewMatrix(c.eye, c.target, c.up)
            proj = p.computeProjectionMatrixFOV(c.fov_y_deg, c.width / c.height, c.near_m, c.far_m)
            p.getCameraImage(c.width, c.height, view, proj, renderer=p.ER_TINY_RENDERER,
                             physicsClientId=w.physics.client_id)
        tiny.append((time.perf_counter() - t) * 1e3)
    return statistics.median(ours), statistics.median(tiny)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="a short run (well under a minute)")
    args = ap.parse_args()
    steps, reps, cam_reps = (1200, 3, 5) if args.quick else (4800, 5, 15)
    with threadpool_limits(1):
        w = holding_world()
        ours_sps, raw_sps = bench_physics(w, steps, reps)
        ours_ms, tiny_ms = bench_cameras(w, cam_reps)
        w.close()
    print(json.dumps({"figure": "physics_steps_per_s", "ours": round(ours_sps, 1),
                      "anchor": round(raw_sps, 1), "unit": "steps/s",
                      "ratio": round(ours_sps / raw_sps, 3)}))
    print(json.dumps({"figure": "camera_set_ms", "ours": round(ours_ms, 2),
                      "anchor": round(tiny_ms, 2), "unit": "ms",
                      "ratio": round(tiny_ms / ours_ms, 3)}))


if __name__ == "__main__":
    main()
