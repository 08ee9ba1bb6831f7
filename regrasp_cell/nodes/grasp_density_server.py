"""grasp_density_server: SE(3) grasp densities of objects (paper 001) over services.

Holds one density per object in memory, in the object's frame (the core `grasp_density` works
in mm; this node converts m <-> mm at its boundary), saved as `<object>.npz` under
`model_folder`. Densities are aligned to an object pose given with each request.

Serves (all regrasp_cell_interfaces/srv unless said otherwise):
- `~/evaluate` (GraspDensityEvaluate): densities of gripper poses (PoseArray, m);
- `~/sample` (GraspDensitySample): n grasps drawn from the aligned density, with densities;
- `~/best_achievable` (GraspDensityBestAchievable): n grasps drawn, sorted by decreasing
  density and checked in that order with `reachability_service` (CheckReachability, batches
  of `reachability_batch`); answers the first reachable grasp and how many were rejected;
- `~/set_density` (GraspDensitySet): load an npz under `model_folder`, or build the initial
  density (section 4.3, `grasp_density.visual_cues.initial_density`) from a PointCloud2;
- `~/set_particles` (GraspDensitySetParticles): a density whose particles are given grasps
  (demonstrations, an expert planner's grasps; paper 001, 6.1), kept in the object frame;
- `~/fit` (GraspDensityFit): empirical density of successful grasps with importance weights
  (eq. 14-15, `grasp_density.importance`), saved under `model_folder`; the grasps are given,
  or read from a grasp-drop campaign's bags under `bag_root` (the successes of one object
  and phase, in the perceived object frame);
- `~/status` (std_srvs/srv/Trigger): the held densities as JSON.
Calls `reachability_service` (regrasp_cell_interfaces/srv/CheckReachability).
Densities are in 1/mm^3 per unit S^3 measure, the core's unit. Frames: requests give poses in
`frame_id` (or an empty frame_id, taken as `frame_id`).
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from regrasp_cell_interfaces.srv import (
    CheckReachability,
    GraspDensityBestAchievable,
    GraspDensityEvaluate,
    GraspDensityFit,
    GraspDensitySample,
    GraspDensitySet,
    GraspDensitySetParticles,
)
from std_srvs.srv import Trigger

from grasp_density import quaternion as quat
from grasp_density.data import successful_grasps
from grasp_density.errors import GraspDensityError
from grasp_density.grasp_drop import MODES
from grasp_density.importance import effective_sample_size, empirical_density, resolve_constant
from grasp_density.se3_density import DEFAULT_SIGMA_R_RAD, DEFAULT_SIGMA_T_MM, SE3Density
from grasp_density.visual_cues import initial_density
from regrasp_cell.bagio import campaign_folder, skipped_note
from regrasp_cell.ros.conversions import points_from_cloud
from regrasp_cell.ros.futures import in_worker, wait_for, wait_until
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.services import guarded, guarded_async

MM_PER_M = 1000.0
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


def _check_object_name(name: str) -> None:
    """Object names become file names: letters, digits, _ and - only."""
    if not _NAME.match(name):
        raise ValueError(f"object: expected a plain name (letters, digits, _ and -), got {name!r}")


@dataclass(frozen=True)
class GraspDensityServerConfig:
    model_folder: str = param("bags/models/grasp_density", "folder of the saved densities (npz)")
    bag_root: str = param("bags", "folder whose campaign sub-folders the fit service may read")
    load_at_start: bool = param(True, "load every <object>.npz of model_folder at start")
    frame_id: str = param("world", "frame of the poses and clouds of requests and answers")
    max_samples: int = param(10_000, "most grasps one sample / best_achievable request draws",
                             runtime=True)
    max_queries: int = param(100_000, "most poses one evaluate / fit request holds",
                             runtime=True)
    max_cloud_points: int = param(500_000, "most points of a set_density cloud", runtime=True)
    n_particles: int = param(1000, "particles of an initial density when the request says 0")
    max_particles: int = param(20_000, "most particles of an initial density")
    sigma_t_mm: float = param(DEFAULT_SIGMA_T_MM, "position bandwidth of initial densities (mm)")
    sigma_r_rad: float = param(DEFAULT_SIGMA_R_RAD, "rotation bandwidth of initial densities")
    edge_radius_mm: float = param(8.0, "neighbourhood radius of the edge detector (mm)")
    cloud_voxel_mm: float = param(
        2.0, "a set_density cloud is first reduced to one point per voxel of this size (mm): "
        "caps the neighbours of a point and so the cost per point; at most edge_radius_mm / 3")
    segment_length_mm: float = param(20.0, "longest edge segment of an initial density (mm)")
    reachability_service: str = param(
        "/robot_driver/check_reachability", "CheckReachability service of the arm"
    )
    reachability_batch: int = param(50, "grasps per reachability call, in density order")
    reachability_timeout_s: float = param(10.0, "longest wait for one reachability answer (wall s)")
    seed: int = param(0, "seed of sampling and of initial densities")

    def __post_init__(self) -> None:
        for name in ("max_samples", "max_queries", "max_cloud_points", "n_particles",
                     "max_particles", "reachability_batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.n_particles > self.max_particles:
            raise ValueError("n_particles must be <= max_particles")
        if self.cloud_voxel_mm > self.edge_radius_mm / 3:
            raise ValueError("cloud_voxel_mm must be <= edge_radius_mm / 3 (the edge detector's "
                             f"spacing), got {self.cloud_voxel_mm}")
        for name in ("sigma_t_mm", "sigma_r_rad", "edge_radius_mm", "segment_length_mm",
                     "reachability_timeout_s", "cloud_voxel_mm"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value}")
        if not self.model_folder:
            raise ValueError("model_folder must name a folder")


def poses_to_arrays(poses: list[Pose], field: str) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3) in mm and unit quaternions (n, 4) of poses in m; ValueError naming
    `field[i]` for a non-finite pose or a zero quaternion."""
    raw = np.array(
        [[p.position.x, p.position.y, p.position.z,
          p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w] for p in poses],
        dtype=float,
    ).reshape(-1, 7)
    bad = ~np.all(np.isfinite(raw), axis=1)
    if bad.any():
        raise ValueError(f"{field}[{int(np.flatnonzero(bad)[0])}]: pose is not finite")
    norms = np.linalg.norm(raw[:, 3:], axis=1)
    zero = norms < quat.MIN_QUATERNION_NORM
    if zero.any():
        raise ValueError(f"{field}[{int(np.flatnonzero(zero)[0])}]: zero quaternion")
    return raw[:, :3] * MM_PER_M, raw[:, 3:] / norms[:, None]


def _grasp_arrays(poses: list[Pose], limit: int, limit_name: str) -> tuple[np.ndarray, np.ndarray]:
    """A request's `grasps.poses` as positions (mm) and quaternions, 1..limit of them."""
    if not poses:
        raise ValueError("grasps.poses: empty, give at least one grasp")
    if len(poses) > limit:
        raise ValueError(f"grasps.poses: more than {limit_name}={limit}")
    return poses_to_arrays(poses, "grasps.poses")


def arrays_to_poses(positions_mm: np.ndarray, quaternions: np.ndarray) -> list[Pose]:
    out = []
    for p, q in zip(positions_mm / MM_PER_M, quaternions, strict=True):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
        q = q / np.linalg.norm(q)
        pose.orientation.x, pose.orientation.y = float(q[0]), float(q[1])
        pose.orientation.z, pose.orientation.w = float(q[2]), float(q[3])
        out.append(pose)
    return out


def transform_mm(pose: Pose, field: str) -> np.ndarray:
    """4x4 T (translation in mm) of a pose in m; ValueError naming `field`."""
    p, q = poses_to_arrays([pose], field)
    return quat.pose_matrix(p[0], q[0])


def to_object_frame(
    T_world_object: np.ndarray, positions_mm: np.ndarray, quaternions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Grasp poses given in the world frame, expressed in the object frame (T_object_world x)."""
    R = T_world_object[:3, :3]
    p = (positions_mm - T_world_object[:3, 3]) @ R
    q_object = quat.from_matrix(R)
    return p, quat.multiply(quat.conjugate(q_object)[None, :], quaternions)


class GraspDensityServer(CellNode):
    """Serves per-object SE(3) grasp densities (`grasp_density.SE3Density`)."""

    config_type = GraspDensityServerConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("grasp_density_server", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self.densities: dict[str, SE3Density] = {}
        self.sources: dict[str, str] = {}
        self._rng = np.random.default_rng(self.config.seed)
        self._folder = Path(self.config.model_folder)
        if self.config.load_at_start and self._folder.is_dir():
            for path in sorted(self._folder.glob("*.npz")):
                if not _NAME.match(path.stem):
                    continue
                try:
                    self._hold(path.stem, SE3Density.load(path), f"loaded {path.name}")
                except (OSError, KeyError, ValueError) as error:
                    self.get_logger().error(f"cannot load {path}: {error}")
        # own callback group: the best_achievable callback awaits this client's answers
        self._reach = self.create_client(
            CheckReachability, self.config.reachability_service,
            callback_group=ReentrantCallbackGroup(),
        )
        self.create_service(GraspDensityEvaluate, "~/evaluate", guarded(self, self._on_evaluate))
        self.create_service(GraspDensitySample, "~/sample", guarded(self, self._on_sample))
        # its own group: while it awaits the reachability service, the node's other services
        # (in the default, mutually exclusive group) go on being answered
        self.create_service(
            GraspDensityBestAchievable, "~/best_achievable",
            guarded_async(self, self._on_best_achievable),
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        # its own group: an initial density is computed in a worker thread meanwhile the node's
        # other services are answered (`_wake` resumes the callback when it is done)
        set_group = MutuallyExclusiveCallbackGroup()
        self._wake = self.create_guard_condition(lambda: None, callback_group=set_group)
        self.create_service(GraspDensitySet, "~/set_density", guarded_async(self, self._on_set),
                            callback_group=set_group)
        self.create_service(
            GraspDensitySetParticles, "~/set_particles", guarded(self, self._on_set_particles)
        )
        self.create_service(GraspDensityFit, "~/fit", guarded(self, self._on_fit))
        self.create_service(Trigger, "~/status", guarded(self, self._on_status))

    def apply_runtime_config(self, old: GraspDensityServerConfig,
                             new: GraspDensityServerConfig) -> None:
        """`ros2 param set` of a request limit: the next request is checked against it."""
        for density in self.densities.values():
            density.max_samples = new.max_samples
            density.max_queries = new.max_queries

    # ------------------------------------------------------------------ helpers
    def _hold(self, name: str, density: SE3Density, source: str) -> None:
        density.max_samples = self.config.max_samples
        density.max_queries = self.config.max_queries
        self.densities[name] = density
        self.sources[name] = source

    def _density(self, name: str, field: str = "object") -> SE3Density:
        density = self.densities.get(name)
        if density is None:
            raise ValueError(
                f"{field}: no density for {name!r}; known: {sorted(self.densities)}"
            )
        return density

    def _check_frame(self, frame_id: str, field: str) -> None:
        if frame_id not in ("", self.config.frame_id):
            raise ValueError(
                f"{field}.header.frame_id: expected {self.config.frame_id!r} or empty, "
                f"got {frame_id!r}"
            )

    def _aligned(self, name: str, object_pose: PoseStamped) -> SE3Density:
        density = self._density(name)
        self._check_frame(object_pose.header.frame_id, "object_pose")
        return density.aligned(transform_mm(object_pose.pose, "object_pose.pose"))

    def _count(self, n: int, field: str = "n") -> int:
        if not 1 <= n <= self.config.max_samples:
            raise ValueError(f"{field}: expected 1 .. {self.config.max_samples}, got {n}")
        return int(n)

    def _save(self, name: str, density: SE3Density) -> str:
        self._folder.mkdir(parents=True, exist_ok=True)
        path = self._folder / f"{name}.npz"
        density.save(path)
        return str(path)

    def _header_frame(self, object_pose: PoseStamped) -> str:
        return object_pose.header.frame_id or self.config.frame_id

    # ----------------------------------------------------------------- services
    def _on_evaluate(
        self, request: GraspDensityEvaluate.Request, response: GraspDensityEvaluate.Response
    ) -> GraspDensityEvaluate.Response:
        self._density(request.object)
        self._check_frame(request.grasps.header.frame_id, "grasps")
        if not request.grasps.poses:
            raise ValueError("grasps.poses: empty, give at least one gripper pose")
        if len(request.grasps.poses) > self.config.max_queries:
            raise ValueError(f"grasps.poses: more than max_queries={self.config.max_queries}")
        p, q = poses_to_arrays(request.grasps.poses, "grasps.poses")
        response.densities = self._aligned(request.object, request.object_pose).evaluate(
            p, q
        ).tolist()
        response.success = True
        response.message = f"{len(p)} grasps evaluated"
        return response

    def _on_sample(
        self, request: GraspDensitySample.Request, response: GraspDensitySample.Response
    ) -> GraspDensitySample.Response:
        n = self._count(request.n)
        aligned = self._aligned(request.object, request.object_pose)
        if request.sort_by_density:
            p, q, d = aligned.sample_sorted(n, rng=self._rng)
        else:
            p, q = aligned.sample(n, rng=self._rng)
            d = aligned.evaluate(p, q)
        response.grasps.header.frame_id = self._header_frame(request.object_pose)
        response.grasps.header.stamp = self.get_clock().now().to_msg()
        response.grasps.poses = arrays_to_poses(p, q)
        response.densities = d.tolist()
        response.success = True
        response.message = f"{n} grasps drawn from {request.object!r}"
        return response

    async def _check_reachable(self, poses: PoseArray) -> CheckReachability.Response:
        name = self.config.reachability_service
        deadline = time.monotonic() + self.config.reachability_timeout_s
        await wait_until(lambda: self._reach.service_is_ready() or time.monotonic() > deadline)
        if not self._reach.service_is_ready():
            raise RuntimeError(f"reachability service {name} is not available")
        answer = await wait_for(
            self, self._reach.call_async(CheckReachability.Request(poses=poses)),
            self.config.reachability_timeout_s, steady=True,
        )
        if answer is None:
            raise RuntimeError(f"reachability service {name} did not answer")
        if not answer.success:
            raise RuntimeError(f"reachability check failed: {answer.message}")
        if len(answer.reachable) != len(poses.poses):
            raise RuntimeError(
                f"reachability service answered {len(answer.reachable)} flags for "
                f"{len(poses.poses)} poses"
            )
        return answer

    async def _on_best_achievable(
        self,
        request: GraspDensityBestAchievable.Request,
        response: GraspDensityBestAchievable.Response,
    ) -> GraspDensityBestAchievable.Response:
        n = self._count(request.n)
        aligned = self._aligned(request.object, request.object_pose)
        p, q, d = aligned.sample_sorted(n, rng=self._rng)
        poses = arrays_to_poses(p, q)
        frame = self._header_frame(request.object_pose)
        batch = self.config.reachability_batch
        for start in range(0, n, batch):
            chunk = PoseArray(poses=poses[start : start + batch])
            chunk.header.frame_id = frame
            chunk.header.stamp = self.get_clock().now().to_msg()
            try:
                answer = await self._check_reachable(chunk)
            except RuntimeError as error:
                response.success = False
                response.message = str(error)
                return response
            response.checked = start + len(chunk.poses)
            hits = np.flatnonzero(np.asarray(answer.reachable, dtype=bool))
            if hits.size:
                k = int(hits[0])
                i = start + k
                response.grasp.header = chunk.header
                response.grasp.pose = poses[i]
                response.density = float(d[i])
                response.rejected = i
                if len(answer.position_error_m) > k:
                    response.position_error_m = float(answer.position_error_m[k])
                if len(answer.orientation_error_rad) > k:
                    response.orientation_error_rad = float(answer.orientation_error_rad[k])
                response.success = True
                response.message = f"grasp {i + 1} of {n} by density is reachable"
                return response
        response.rejected = n
        response.success = False
        response.message = f"none of the {n} grasps drawn from {request.object!r} is reachable"
        return response

    async def _on_set(
        self, request: GraspDensitySet.Request, response: GraspDensitySet.Response
    ) -> GraspDensitySet.Response:
        _check_object_name(request.object)
        has_cloud = request.cloud.width * request.cloud.height > 0
        if bool(request.path) == has_cloud:
            raise ValueError("path, cloud: give exactly one of an npz path and a point cloud")
        if request.path:
            root = self._folder.resolve()
            path = (root / request.path).resolve()
            if root not in path.parents or path.suffix != ".npz":
                raise ValueError(f"path: {request.path!r} is not an npz file under {root}")
            if not path.is_file():
                raise ValueError(f"path: {request.path!r} does not exist under {root}")
            try:
                density = SE3Density.load(path)
            except (OSError, KeyError, ValueError) as error:
                raise ValueError(f"path: cannot read {request.path!r}: {error}") from error
            source = f"loaded {path.name}"
        else:
            density = await in_worker(lambda: self._initial_density(request), self._wake)
            count = request.cloud.width * request.cloud.height
            source = f"initial density of a {count}-point cloud"
        return self._stored(request, response, density, f"{source}, "
                            f"{density.n_particles_} particles")

    def _on_set_particles(
        self, request: GraspDensitySetParticles.Request, response: GraspDensitySetParticles.Response
    ) -> GraspDensitySetParticles.Response:
        _check_object_name(request.object)
        self._check_frame(request.grasps.header.frame_id, "grasps")
        self._check_frame(request.object_pose.header.frame_id, "object_pose")
        p, q = _grasp_arrays(request.grasps.poses, self.config.max_particles, "max_particles")
        p, q = to_object_frame(transform_mm(request.object_pose.pose, "object_pose.pose"), p, q)
        bandwidths = {}
        for name in ("sigma_t_mm", "sigma_r_rad"):
            value = getattr(request, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a finite value >= 0 (0 = the server's), "
                                 f"got {value}")
            bandwidths[name] = value or getattr(self.config, name)
        density = SE3Density(**bandwidths).fit(p, q)
        return self._stored(request, response, density, f"{len(p)} given grasps as particles")

    def _stored(self, request: Any, response: Any, density: SE3Density, source: str) -> Any:
        """Hold `density` as the request's object (and save it when asked): the answer."""
        self._hold(request.object, density, source)
        if request.save:
            response.saved_path = self._save(request.object, density)
        response.n_particles = int(density.n_particles_)
        response.success = True
        response.message = f"{request.object!r}: {source}"
        return response

    def _initial_density(self, request: GraspDensitySet.Request) -> SE3Density:
        self._check_frame(request.cloud.header.frame_id, "cloud")
        self._check_frame(request.object_pose.header.frame_id, "object_pose")
        n = request.n_particles or self.config.n_particles
        if n > self.config.max_particles:
            raise ValueError(
                f"n_particles: at most max_particles={self.config.max_particles}, got {n}"
            )
        count = request.cloud.width * request.cloud.height
        if count > self.config.max_cloud_points:
            raise ValueError(
                f"cloud: {count} points exceed max_cloud_points={self.config.max_cloud_points}"
            )
        try:
            points = points_from_cloud(request.cloud).astype(float)
        except ValueError as error:
            raise ValueError(f"cloud: {error}") from error
        points = points[np.all(np.isfinite(points), axis=1)] * MM_PER_M
        T = transform_mm(request.object_pose.pose, "object_pose.pose")
        points = (points - T[:3, 3]) @ T[:3, :3]
        try:
            return initial_density(
                points, n_particles=int(n), rng=self._rng,
                radius_mm=self.config.edge_radius_mm,
                segment_length_mm=self.config.segment_length_mm,
                sigma_t_mm=self.config.sigma_t_mm, sigma_r_rad=self.config.sigma_r_rad,
                voxel_mm=self.config.cloud_voxel_mm,
            )
        except GraspDensityError as error:
            raise ValueError(f"cloud: no initial density: {error}") from error
        except ValueError as error:
            raise ValueError(f"cloud: {error}") from error

    def _on_fit(
        self, request: GraspDensityFit.Request, response: GraspDensityFit.Response
    ) -> GraspDensityFit.Response:
        _check_object_name(request.object)
        source_name = request.source or request.object
        h = self._density(source_name, "source" if request.source else "object")
        skipped: list[str] = []
        if request.campaign:
            (p, q), m = self._campaign_grasps(request, skipped), 0
        else:
            p, q, m = self._given_grasps(request)
        k = len(p)
        if m:
            objects = [transform_mm(pose, f"object_poses.poses[{j}]")
                       for j, pose in enumerate(request.object_poses.poses)]
            if m == 1:
                p, q = to_object_frame(objects[0], p, q)
            else:
                rows = [to_object_frame(T, p[j : j + 1], q[j : j + 1])
                        for j, T in enumerate(objects)]
                p = np.vstack([r[0] for r in rows])
                q = np.vstack([r[1] for r in rows])
        if request.weighting == GraspDensityFit.Request.PAPER_CONSTANT:
            C: float | str = "paper"
        elif request.weighting == GraspDensityFit.Request.GIVEN_CONSTANT:
            C = float(request.importance_constant)
            if not (np.isfinite(C) and C >= 0):
                raise ValueError(f"importance_constant: expected a finite value >= 0, got {C}")
        elif request.weighting == GraspDensityFit.Request.UNIFORM_PRIOR:
            C = 0.0
        else:
            raise ValueError(f"weighting: expected 0, 1 or 2, got {request.weighting}")
        for name in ("sigma_t_mm", "sigma_r_rad"):
            value = getattr(request, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a finite value >= 0 (0 = h's), got {value}")
        density = empirical_density(
            h, p, q, C=C,
            sigma_t_mm=request.sigma_t_mm or None, sigma_r_rad=request.sigma_r_rad or None,
        )
        self._hold(request.object, density, f"empirical density of {k} grasps from {source_name!r}")
        response.saved_path = self._save(request.object, density)
        response.n_particles = int(density.n_particles_)
        response.importance_constant = resolve_constant(h, C)
        response.weights = density.weights_.tolist()
        response.effective_sample_size = effective_sample_size(density.weights_)
        response.success = True
        response.message = (
            f"{request.object!r}: empirical density of {k} grasps, "
            f"ESS {response.effective_sample_size:.1f}"
        )
        for note in skipped:
            self.get_logger().warning(f"fit {request.object}: skipped {note}")
        response.message += skipped_note(skipped)
        return response

    def _given_grasps(
        self, request: GraspDensityFit.Request
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """The request's grasps (mm, quaternions) and the count of its object poses."""
        if request.object_poses.poses:  # else the grasps are in the object frame, any name
            self._check_frame(request.grasps.header.frame_id, "grasps")
            self._check_frame(request.object_poses.header.frame_id, "object_poses")
        p, q = _grasp_arrays(request.grasps.poses, self.config.max_queries, "max_queries")
        m = len(request.object_poses.poses)
        if m not in (0, 1, len(p)):
            raise ValueError(f"object_poses.poses: expected 0, 1 or {len(p)} poses, got {m}")
        return p, q, m

    def _campaign_grasps(self, request: GraspDensityFit.Request, skipped: list[str]
                         ) -> tuple[np.ndarray, np.ndarray]:
        """The recorded successes of one object and phase of a campaign under `bag_root`, in
        the perceived object frame (mm, quaternions); only folders directly under it. A note
        per bag that could not be read is added to `skipped`."""
        if request.grasps.poses or request.object_poses.poses:
            raise ValueError("grasps: give either grasps or a campaign, not both")
        try:
            folder = campaign_folder(self.config.bag_root, request.campaign)
        except ValueError as error:
            raise ValueError(f"campaign: {error}") from None
        if not (folder / "index.jsonl").is_file():
            raise ValueError(
                f"campaign: {request.campaign!r} is not a campaign folder under {folder.parent}")
        mode = request.campaign_mode or "initial"
        if mode not in MODES:
            raise ValueError(f"campaign_mode: expected one of {MODES}, got {mode!r}")
        _check_object_name(request.campaign_object)
        grasps, notes = successful_grasps(folder, request.campaign_object, mode)
        skipped.extend(notes)
        if not grasps:
            raise ValueError(f"campaign: no successful {mode} grasps of "
                             f"{request.campaign_object!r} recorded in {request.campaign!r}")
        if len(grasps) > self.config.max_queries:
            raise ValueError(f"campaign: more than max_queries={self.config.max_queries} grasps")
        T = np.stack(grasps)
        return T[:, :3, 3] * MM_PER_M, quat.from_matrix(T[:, :3, :3])

    def _on_status(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = True
        response.message = json.dumps({
            "model_folder": str(self._folder),
            "objects": {
                name: {
                    "n_particles": int(d.n_particles_),
                    "sigma_t_mm": float(d.sigma_t_mm),
                    "sigma_r_rad": float(d.sigma_r_rad),
                    "source": self.sources[name],
                }
                for name, d in sorted(self.densities.items())
            },
        })
        return response


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: GraspDensityServer(), args)
