"""Depth cameras of the simulated cell: ray-cast depth with a Kinect-like noise model.

Depth is rendered by casting one ray per pixel against the scene's *collision* geometry at the
current poses with Open3D's RaycastingScene (Embree), one thread. Measured here (bench/sim.py,
loaded 2-core machine): a set of 4 views of 320 x 240 with noise and organized clouds takes
about 50 ms, against about 140 ms for pybullet's ER_TINY_RENDERER on the same views and about
200 ms per view for pybullet.rayTestBatch; it also gives the exact body and link each pixel
hit. Depth agrees with ER_TINY_RENDERER to < 0.1 mm on boxes (test_camera.py). Images are
rendered only when asked, never on ordinary steps.

Not modelled: lateral noise and flying pixels at depth edges, IR shadows between projector
and sensor, multipath; the robot is seen through its convex collision hulls. The rig reads
the scene through :class:`CameraScene` (a :class:`~regrasp_cell.sim.world.SimWorld` is one).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import open3d as o3d
import pybullet as p
from scipy.spatial import ConvexHull, QhullError

from regrasp_cell.sim.errors import UnknownObjectError
from regrasp_cell.sim.physics import Physics
from regrasp_cell.sim.randomization import HiddenParams
from regrasp_cell.sim.reality_gap import GAP_STREAM, RealityGap, edge_pixels
from regrasp_cell.sim.scene import CameraConfig, CameraNoiseConfig

Mesh = tuple[np.ndarray, np.ndarray]  # vertices (n, 3) float, triangles (m, 3) int


@dataclass
class DepthFrame:
    """One depth image and its organized point cloud in the world frame.

    ``depth_m``/``points_world`` hold NaN where there is no return (miss, dropout, out of
    range). ``body_ids``/``link_ids`` say what each pixel's ray hit (-1: nothing), also for
    dropped pixels; ``true_depth_m`` is the noise-free depth. Both are ground truth for
    evaluation and tests only.
    """

    camera: str
    stamp_ns: int
    depth_m: np.ndarray
    points_world: np.ndarray
    body_ids: np.ndarray
    link_ids: np.ndarray
    true_depth_m: np.ndarray
    T_world_camera: np.ndarray
    K: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.depth_m)

    def points(self) -> np.ndarray:
        """The valid points as an (N, 3) float32 array (unorganized)."""
        return self.points_world[self.valid]


def _hull(points: np.ndarray) -> Mesh | None:
    pts = np.asarray(points, float)
    if len(pts) < 4:
        return None
    try:
        h = ConvexHull(pts)
    except QhullError:
        return None
    return pts, h.simplices.astype(np.int64)


def _obj_parts(path: str, scale: np.ndarray) -> list[np.ndarray]:
    """Vertex sets of the shapes ('o'/'g' groups) of an OBJ file, as pybullet hulls them.

    Hand-written: Open3D's reader merges the groups, but pybullet makes one convex hull per
    shape (e.g. the V-HACD parts of duck_vhacd.obj), so the groups must stay apart.
    """
    verts: list[list[float]] = []
    groups: list[list[int]] = [[]]
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith(("o ", "g ")):
                if groups[-1]:
                    groups.append([])
            elif line.startswith("f "):
                for tok in line.split()[1:]:
                    i = int(tok.split("/")[0])
                    groups[-1].append(i - 1 if i > 0 else len(verts) + i)
    V = np.asarray(verts, float).reshape(-1, 3) * scale
    parts = [V[np.unique(g)] for g in groups if g]
    return parts if parts else ([V] if len(V) else [])


def _primitive(geom: int, dims: tuple[float, ...]) -> Mesh | None:
    if geom == p.GEOM_BOX:
        m = o3d.geometry.TriangleMesh.create_box(*dims)
        m.translate(-0.5 * np.asarray(dims, float))
    elif geom == p.GEOM_SPHERE:
        m = o3d.geometry.TriangleMesh.create_sphere(dims[0], resolution=16)
    elif geom == p.GEOM_CYLINDER:
        m = o3d.geometry.TriangleMesh.create_cylinder(dims[1], dims[0], resolution=32)
    elif geom == p.GEOM_CAPSULE:
        r, h = dims[1], dims[0]
        cyl = o3d.geometry.TriangleMesh.create_cylinder(r, h, resolution=24)
        top = o3d.geometry.TriangleMesh.create_sphere(r, resolution=12).translate((0, 0, h / 2))
        bot = o3d.geometry.TriangleMesh.create_sphere(r, resolution=12).translate((0, 0, -h / 2))
        m = cyl + top + bot
    elif geom == p.GEOM_PLANE:
        m = o3d.geometry.TriangleMesh.create_box(20.0, 20.0, 1e-3).translate((-10, -10, -1e-3))
    else:
        return None
    return np.asarray(m.vertices), np.asarray(m.triangles, dtype=np.int64)


class _SceneMesher:
    """Triangle meshes of every collision shape, cached per (body, link) in the link COM frame."""

    def __init__(self, client_id: int) -> None:
        self.cid = client_id
        self.cache: dict[tuple[int, int], Mesh | None] = {}
        self.file_cache: dict[tuple[str, tuple[float, ...]], list[Mesh]] = {}

    def link_mesh(self, body: int, link: int) -> Mesh | None:
        key = (body, link)
        if key not in self.cache:
            self.cache[key] = self._build(body, link)
        return self.cache[key]

    def _build(self, body: int, link: int) -> Mesh | None:
        meshes: list[Mesh] = []
        for index, sd in enumerate(p.getCollisionShapeData(body, link,
                                                           physicsClientId=self.cid)):
            geom, dims, fname = sd[2], tuple(sd[3]), sd[4]
            lpos, lorn = np.asarray(sd[5]), np.asarray(sd[6])
            if geom == p.GEOM_MESH:
                name = fname.decode() if isinstance(fname, bytes) else str(fname)
                if name and os.path.isfile(name):
                    fk = (name, dims)
                    if fk not in self.file_cache:
                        parts = _obj_parts(name, np.asarray(dims, float))
                        self.file_cache[fk] = [m for m in map(_hull, parts) if m is not None]
                    local = self.file_cache[fk]
                else:
                    # meshes made from vertices, one hull per part of a compound: without
                    # collisionShapeIndex pybullet returns the vertices of all parts (their hull
                    # made a pan a solid puck), in the link COM frame either way
                    _, v = p.getMeshData(body, link, collisionShapeIndex=index,
                                         physicsClientId=self.cid)
                    m = _hull(np.asarray(v, float))
                    meshes.extend([m] if m is not None else [])
                    continue
            else:
                m = _primitive(geom, dims)
                local = [m] if m is not None else []
            R = np.asarray(p.getMatrixFromQuaternion(lorn.tolist())).reshape(3, 3)
            meshes.extend((v @ R.T + lpos, t) for v, t in local)
        if not meshes:
            return None
        verts, tris, off = [], [], 0
        for v, t in meshes:
            verts.append(v)
            tris.append(t + off)
            off += len(v)
        return np.vstack(verts), np.vstack(tris)


class CameraScene(Protocol):
    """What the cameras read of the scene: its bodies, the trial's noise, the armed drops."""

    hidden: HiddenParams
    bodies_version: int

    def body_ids(self) -> list[int]: ...

    def take_camera_drops(self, cameras: list[str]) -> list[bool]: ...


class CameraRig:
    """The world's N depth cameras; renders on request only.

    ``nthreads`` is Embree's thread count for ray casting (0: all cores); 1 keeps a campaign's
    cost on one core.

    With a reality ``gap`` each camera sees the scene from its true pose (the calibrated one
    times its drawn error) while its points are put in the world through the calibrated pose,
    as a real cell's are; its depth gets the camera's offset and flying pixels at depth edges.
    """

    nthreads: int = 1

    def __init__(self, physics: Physics, world: CameraScene,
                 configs: tuple[CameraConfig, ...], gap: RealityGap | None = None) -> None:
        self.physics = physics
        self.world = world
        self.gap = gap
        self.configs = {c.name: c for c in configs}
        self._true_poses = {c.name: self._true_pose(c) for c in configs}
        self._rays = {c.name: self._pixel_rays(c, self._true_poses[c.name]) for c in configs}
        self.reset()

    def _true_pose(self, c: CameraConfig) -> np.ndarray:
        """Where the camera really is: its calibrated pose, times the gap's error if any."""
        T = c.T_world_camera()
        return T if self.gap is None else T @ self.gap.camera(c.name).delta()

    @property
    def names(self) -> list[str]:
        return list(self.configs)

    def reset(self) -> None:
        """Forget the meshes of the old scene and reseed the noise (after a world rebuild)."""
        self._mesher = _SceneMesher(self.physics.client_id)
        self._bodies_version = self.world.bodies_version
        self.reseed(self.world.hidden.noise_seed)

    def reseed(self, noise_seed: int) -> None:
        """One noise generator per camera from the trial's ``noise_seed``."""
        self._rngs = {
            n: np.random.default_rng([noise_seed, k]) for k, n in enumerate(self.configs)
        }
        # the gap's draws come from their own streams: the scene noise stays as without a gap
        self._gap_rngs = {
            n: np.random.default_rng([noise_seed, k, GAP_STREAM])
            for k, n in enumerate(self.configs)
        } if self.gap is not None else {}

    @staticmethod
    def _pixel_rays(c: CameraConfig, T_true: np.ndarray) -> tuple[
            np.ndarray, np.ndarray, o3d.core.Tensor, np.ndarray]:
        """Per-pixel ray directions in the world with unit optical-axis component (t = depth):
        the calibrated camera's eye and directions (where the cell puts a pixel's point), the
        rays cast from the true pose ``T_true`` and their unit directions."""
        K = c.K
        u, v = np.meshgrid(np.arange(c.width, dtype=float), np.arange(c.height, dtype=float))
        d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
        T = c.T_world_camera()
        d_world = d_cam.reshape(-1, 3) @ T[:3, :3].T
        eye = T[:3, 3].copy()
        d_true = d_cam.reshape(-1, 3) @ T_true[:3, :3].T
        eye_true = T_true[:3, 3].copy()
        rays = np.hstack([np.broadcast_to(eye_true, d_true.shape), d_true]).astype(np.float32)
        unit = d_true / np.linalg.norm(d_true, axis=1, keepdims=True)
        return eye, d_world, o3d.core.Tensor(rays), unit

    def noise(self) -> CameraNoiseConfig:
        return self.world.hidden.camera_noise()

    def _build_scene(self) -> tuple[o3d.t.geometry.RaycastingScene, np.ndarray]:
        cid = self.physics.client_id
        if self.world.bodies_version != self._bodies_version:
            # a body was added or removed: pybullet may give a new body an old one's id
            self._mesher.cache.clear()
            self._bodies_version = self.world.bodies_version
        bodies = self.world.body_ids()
        scene = o3d.t.geometry.RaycastingScene()
        ids: list[tuple[int, int]] = []
        for b in bodies:
            nl = p.getNumJoints(b, physicsClientId=cid)
            states = (
                p.getLinkStates(b, list(range(nl)), computeForwardKinematics=True,
                                physicsClientId=cid) if nl else []
            )
            for link in range(-1, nl):
                mesh = self._mesher.link_mesh(b, link)
                if mesh is None:
                    continue
                if link == -1:
                    pos, orn = p.getBasePositionAndOrientation(b, physicsClientId=cid)
                else:
                    pos, orn = states[link][0], states[link][1]
                R = np.asarray(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
                v = (mesh[0] @ R.T + np.asarray(pos)).astype(np.float32)
                gid = scene.add_triangles(
                    o3d.core.Tensor(v), o3d.core.Tensor(mesh[1].astype(np.uint32))
                )
                while len(ids) <= gid:
                    ids.append((-1, -1))
                ids[gid] = (b, link)
        table = np.array([*ids, (-1, -1)], dtype=np.int32)  # last row: INVALID_ID maps to -1
        return scene, table

    def _check(self, name: str) -> CameraConfig:
        if name not in self.configs:
            raise UnknownObjectError(f"no camera named {name!r}; cameras are {self.names!r}")
        return self.configs[name]

    def capture(self, name: str) -> DepthFrame | None:
        """Render one camera now; None when a dropped-frame fault was armed for it."""
        self._check(name)
        frames = self.capture_all([name])
        return frames[name]

    def capture_all(
        self, names: list[str] | None = None, roi: tuple[np.ndarray, np.ndarray] | None = None
    ) -> dict[str, DepthFrame | None]:
        """Render the named cameras (default all) from one scene snapshot.

        With ``roi`` (world-frame box corners lo, hi) only the pixels whose rays can pass
        through the box are rendered (the box's image rectangle; NaN elsewhere): every return
        inside the box is there, most of the image is not. A pose estimate crops to such a box
        anyway, and casting a quarter of a million rays per capture was most of a trial's
        rendering time.
        """
        names = self.names if names is None else list(names)
        for n in names:
            self._check(n)
        out: dict[str, DepthFrame | None] = {}
        scene = table = None
        for n, dropped in zip(names, self.world.take_camera_drops(names), strict=True):
            if dropped:
                out[n] = None
                continue
            if scene is None:
                scene, table = self._build_scene()
            window = (self._window(self.configs[n], roi, self._true_poses[n]) if roi is not None
                      else (0, self.configs[n].height, 0, self.configs[n].width))
            out[n] = self._render(n, scene, table, window)
        return out

    @staticmethod
    def _window(c: CameraConfig, roi: tuple[np.ndarray, np.ndarray],
                T: np.ndarray) -> tuple[int, int, int, int]:
        """Rows v0:v1 and columns u0:u1 of the pixels of the camera at pose ``T`` that can see
        the box (possibly empty); the whole image when the box reaches behind the camera."""
        lo, hi = (np.asarray(b, float).reshape(3) for b in roi)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        cam = (corners - T[:3, 3]) @ T[:3, :3]
        if np.any(cam[:, 2] <= 1e-6):
            return 0, c.height, 0, c.width
        K = c.K
        u = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]
        v = K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
        u0 = int(np.clip(math.floor(u.min()), 0, c.width))
        u1 = int(np.clip(math.ceil(u.max()) + 1, 0, c.width))
        v0 = int(np.clip(math.floor(v.min()), 0, c.height))
        v1 = int(np.clip(math.ceil(v.max()) + 1, 0, c.height))
        return v0, max(v0, v1), u0, max(u0, u1)

    def fused_cloud(self, frames: dict[str, DepthFrame | None] | None = None) -> np.ndarray:
        """All valid points of the given frames (default: a fresh capture) as (N, 3) float32."""
        frames = self.capture_all() if frames is None else frames
        pts = [f.points() for f in frames.values() if f is not None]
        return np.vstack(pts).astype(np.float32) if pts else np.zeros((0, 3), np.float32)

    def _render(
        self, name: str, scene: o3d.t.geometry.RaycastingScene, table: np.ndarray,
        window: tuple[int, int, int, int],
    ) -> DepthFrame:
        c = self.configs[name]
        eye, dirs, rays, unit = self._rays[name]
        v0, v1, u0, u1 = window
        H, W = c.height, c.width
        true_depth = np.full((H, W), np.nan, np.float32)
        depth = np.full((H, W), np.nan, np.float32)
        hit = np.full((H, W, 2), -1, np.int32)
        if v1 > v0 and u1 > u0:
            full = (v1 - v0, u1 - u0) == (H, W)
            pixels = (np.arange(v0, v1)[:, None] * W + np.arange(u0, u1)[None, :]).reshape(-1)
            res = scene.cast_rays(rays if full else o3d.core.Tensor(rays.numpy()[pixels]),
                                  nthreads=self.nthreads)
            t = res["t_hit"].numpy().reshape(v1 - v0, u1 - u0)
            gid = res["geometry_ids"].numpy().astype(np.int64)
            gid = np.where(gid >= len(table) - 1, len(table) - 1, gid)
            hit[v0:v1, u0:u1] = table[gid].reshape(v1 - v0, u1 - u0, 2)
            normals = res["primitive_normals"].numpy().reshape(-1, 3)
            true_depth[v0:v1, u0:u1] = np.where(np.isfinite(t), t, np.nan)
            depth[v0:v1, u0:u1] = self._apply_noise(
                name, true_depth[v0:v1, u0:u1], unit if full else unit[pixels], normals)
        pts = eye[None, None, :] + depth[..., None] * dirs.reshape(H, W, 3)
        return DepthFrame(
            camera=name,
            stamp_ns=self.physics.time_ns,
            depth_m=depth,
            points_world=pts.astype(np.float32),
            body_ids=np.ascontiguousarray(hit[..., 0]),
            link_ids=np.ascontiguousarray(hit[..., 1]),
            true_depth_m=true_depth,
            T_world_camera=c.T_world_camera(),
            K=c.K,
        )

    def _apply_noise(
        self, name: str, z: np.ndarray, unit: np.ndarray, normals: np.ndarray
    ) -> np.ndarray:
        """Kinect-like axial noise sigma(z), random and grazing-angle dropout, quantization."""
        c = self.configs[name]
        nz = self.noise()
        rng = self._rngs[name]
        H, W = z.shape
        zz = z.copy()
        finite = np.isfinite(zz)
        sig = nz.sigma(np.where(finite, zz, 0.0))
        zz = zz + rng.standard_normal((H, W)).astype(np.float32) * sig.astype(np.float32)
        if nz.quantization_m > 0:
            zz = np.round(zz / nz.quantization_m) * nz.quantization_m
        drop = rng.random((H, W)) < nz.dropout
        if nz.grazing_dropout_deg is not None:
            cosang = np.abs(np.einsum("ij,ij->i", unit, normals)).reshape(H, W)
            drop |= finite & (cosang < np.cos(np.radians(nz.grazing_dropout_deg)))
        zz[drop] = np.nan
        if self.gap is not None:
            zz = self._apply_gap(name, z, zz)
        zz[(zz < c.near_m) | (zz > c.far_m)] = np.nan
        return zz.astype(np.float32)

    def _apply_gap(self, name: str, z: np.ndarray, zz: np.ndarray) -> np.ndarray:
        """The gap's depth effects on noisy depth ``zz`` of true depth ``z``: the camera's
        constant offset, then its depth-edge pixels dropped or made flying pixels."""
        assert self.gap is not None
        d = self.gap.config.depth
        rng = self._gap_rngs[name]
        zz = zz + np.float32(self.gap.camera(name).depth_bias_m)
        edge, far = edge_pixels(z, d.edge_jump_m)
        u = rng.random(z.shape)
        drop = edge & (u < d.edge_drop_probability)
        if d.edge_flying:
            flying = edge & ~drop & np.isfinite(far) & np.isfinite(zz)
            mix = rng.random(z.shape)
            zz = np.where(flying, zz + mix * (far - z), zz)
        zz[drop] = np.nan
        return zz
