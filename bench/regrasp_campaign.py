"""Throughput of the regrasp cell against the physics limit of this machine (issues 4, 20, 22).

Runs `cell regrasp` (all nodes in one process, as the main job does) for a small campaign in a
temporary bag root and reads the recorded trials back. Ours: trials / the sum of their wall
durations (start-up excluded). Anchor, in the same run, right after the cell: what the
simulation alone costs for the same trials, i.e. the same physics steps (each trial's simulated
duration times the scene's step rate) in a bare `pybullet.stepSimulation` loop on the cell's
bodies (table, platform, the cube queue, the arm; a cube held in the gripper, the costlier of a
trial's contact states: about 1.6x a world at rest), plus, per pose estimate of the trials,
one capture's rays (the 4 views' pixels that can see an in-hand crop box, as the cell casts
them) in a bare Open3D RaycastingScene of the same posed collision meshes. Figure:
trials_per_s_vs_physics_limit, ours over the anchor's trials/s (1.0 = the cell costs no more
than its physics and rays). --quick runs 8 trials, the full run 60.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
import pybullet as p
from sim import holding_world  # bench/sim.py: the same scene with a cube held in the gripper

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from regrasp_cell.bagio import read_campaign  # noqa: E402
from regrasp_cell.regrasp.dataset import TRIALS_TOPIC  # noqa: E402
from regrasp_cell.regrasp.task import hand_roi  # noqa: E402
from regrasp_cell.sim.cell import SimCell  # noqa: E402

ESTIMATES_TOPIC = "/pose_estimator/estimates"
QUICK_TRIALS, FULL_TRIALS = 8, 60


@dataclass(frozen=True)
class CampaignCost:
    """What the cell's trials took: wall s, simulated s, and the pose estimates (captures)."""

    trials: int
    wall_s: float
    sim_s: float
    captures: int
    total_s: float


def run_cell(trials: int, overrides: list[str]) -> CampaignCost:
    """One `cell regrasp` campaign of `trials` trials; its recorded costs."""
    env = {**os.environ, "PYTHONPATH": str(REPO),
           "ROS_DOMAIN_ID": str(150 + os.getpid() % 80),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    with tempfile.TemporaryDirectory() as root:
        command = [str(Path(sys.executable).parent / "cell"), "regrasp"]
        for key, value in {
            "regrasp_runner.campaign": "bench", "regrasp_runner.trials": trials,
            "regrasp_runner.show_progress": "false", "bag_recorder.bag_root": root,
        }.items():
            command += ["--set", f"{key}={value}"]
        for override in overrides:
            command += ["--set", override]
        started = time.monotonic()
        done = subprocess.run(command, env=env, capture_output=True, text=True, cwd=REPO)
        total_s = time.monotonic() - started
        if done.returncode != 0:
            sys.exit(f"cell regrasp failed:\n{done.stderr[-3000:]}")
        read = read_campaign(Path(root) / "bench", topics=[TRIALS_TOPIC, ESTIMATES_TOPIC])
    records = [m.msg for t in read.trials for m in t.messages.get(TRIALS_TOPIC, [])]
    captures = sum(len(t.messages.get(ESTIMATES_TOPIC, [])) for t in read.trials)
    return CampaignCost(trials=len(records), wall_s=sum(r.wall_duration_s for r in records),
                        sim_s=sum(r.duration_s for r in records), captures=captures,
                        total_s=total_s)


def bare_physics_s(cell: SimCell, steps: int) -> float:
    """Wall s of `steps` bare pybullet steps of the cell's world."""
    cid = cell.physics.client_id
    started = time.perf_counter()
    for _ in range(steps):
        p.stepSimulation(physicsClientId=cid)
    return time.perf_counter() - started


def posed_meshes(cell: SimCell) -> list[tuple[o3d.core.Tensor, o3d.core.Tensor]]:
    """Every collision mesh of the world at its current pose, as Open3D tensors."""
    rig, cid = cell.cameras, cell.physics.client_id
    meshes = []
    for body in cell.world.body_ids():
        for link in range(-1, p.getNumJoints(body, physicsClientId=cid)):
            mesh = rig._mesher.link_mesh(body, link)
            if mesh is None:
                continue
            if link == -1:
                pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
            else:
                pos, orn = p.getLinkState(body, link, computeForwardKinematics=True,
                                          physicsClientId=cid)[:2]
            R = np.asarray(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
            meshes.append((o3d.core.Tensor((mesh[0] @ R.T + np.asarray(pos)).astype(np.float32)),
                           o3d.core.Tensor(mesh[1].astype(np.uint32))))
    return meshes


def bare_rays_s(cell: SimCell, captures: int) -> float:
    """Wall s of `captures` in-hand captures' rays in bare Open3D: a scene of the posed meshes
    built and the 4 views' rays through the hand's crop box cast, per capture."""
    rig = cell.cameras
    tool_m, _ = cell.arm.tool_pose()
    T_world_hand = np.eye(4)
    T_world_hand[:3, 3] = tool_m
    roi = hand_roi(T_world_hand)
    rays = []
    for name, config in rig.configs.items():
        v0, v1, u0, u1 = rig._window(config, roi, rig._true_poses[name])
        pixels = (np.arange(v0, v1)[:, None] * config.width + np.arange(u0, u1)[None, :])
        rays.append(o3d.core.Tensor(rig._rays[name][2].numpy()[pixels.reshape(-1)]))
    meshes = posed_meshes(cell)
    started = time.perf_counter()
    for _ in range(captures):
        scene = o3d.t.geometry.RaycastingScene()
        for vertices, triangles in meshes:
            scene.add_triangles(vertices, triangles)
        for view in rays:
            scene.cast_rays(view, nthreads=1)
    return time.perf_counter() - started


def figure(name: str, ours: float, anchor: float, unit: str, **extra: object) -> str:
    return json.dumps({"figure": name, "ours": round(ours, 3), "anchor": round(anchor, 3),
                       "unit": unit, "ratio": round(ours / anchor, 3), **extra})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--trials", type=int, default=None)
    parser.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="cell parameter override (repeatable), e.g. for an A/B of a lever")
    args = parser.parse_args()
    trials = args.trials or (QUICK_TRIALS if args.quick else FULL_TRIALS)
    cost = run_cell(trials, args.set)
    cell = holding_world()
    try:
        steps = round(cost.sim_s * cell.physics.rate_hz)
        physics_s = bare_physics_s(cell, steps)
        rays_s = bare_rays_s(cell, cost.captures)
    finally:
        cell.close()
    ours = cost.trials / cost.wall_s
    limit = cost.trials / (physics_s + rays_s)
    print(f"{cost.trials} trials: {cost.wall_s:.1f} wall s in trials ({cost.total_s:.1f} s with "
          f"start-up), {cost.sim_s:.1f} sim s = {steps} steps; anchor: physics {physics_s:.1f} s, "
          f"{cost.captures} captures' rays {rays_s:.2f} s", file=sys.stderr)
    print(figure("trials_per_s_vs_physics_limit", ours, limit, "trials/s", trials=cost.trials,
                 anchor_name="the same trials' physics steps in a bare pybullet loop and their "
                             "rays in bare Open3D"))
    print(json.dumps({"figure": "campaign_wall_s", "ours": round(cost.total_s, 1), "anchor": None,
                      "unit": "s", "ratio": None, "trials": cost.trials}))


if __name__ == "__main__":
    main()
