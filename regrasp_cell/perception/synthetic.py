"""Synthetic depth scans for tests and benchmarks: ray-cast meshes with Kinect-like noise.

Open3D's RaycastingScene does the ray casting; the noise model is written here (no library
has one): depth-dependent Gaussian noise sigma(z) = sigma_ref (z / z_ref)^2, depth quantization
with a step that grows like z^2 (disparity quantization), random dropout and dropout at grazing
incidence. Views are organized (H, W, 3) world-frame arrays with NaN where a pixel has no depth;
the fused cloud is their concatenation, as the camera nodes publish it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from .cloud import Box

TABLE_EXTENT_M = (1.2, 0.8, 0.04)


@dataclass(frozen=True)
class DepthNoise:
    """Kinect-like depth noise; sigma and quantization step are given at the reference depth.

    extrinsic_sigma_m / extrinsic_sigma_deg draw one calibration error per view (translation
    and rotation of the camera pose used to map its points into the world), the systematic
    error that independent per-pixel noise leaves out when views are fused.
    """

    sigma_m: float = 0.0015
    reference_depth_m: float = 0.7
    quantization_m: float = 0.001
    dropout: float = 0.02
    max_incidence_deg: float = 80.0
    extrinsic_sigma_m: float = 0.0
    extrinsic_sigma_deg: float = 0.0


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics: image size and horizontal field of view."""

    width: int = 320
    height: int = 240
    hfov_deg: float = 50.0

    @property
    def intrinsic_matrix(self) -> np.ndarray:
        """3x3 pinhole intrinsic matrix (pixels)."""
        f = (self.width / 2.0) / np.tan(np.deg2rad(self.hfov_deg) / 2.0)
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0, 0, 1.0]])


def look_at(eye: Sequence[float], target: Sequence[float],
            up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera of a camera at eye looking at target (optical z forward, x right, y down)."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def ring_of_cameras(n_views: int, target: Sequence[float], *, distance_m: float = 0.7,
                    elevation_deg: float = 45.0, azimuth0_deg: float = 45.0) -> list[np.ndarray]:
    """n_views cameras evenly spaced in azimuth around target, all looking at it."""
    t = np.asarray(target, dtype=float)
    el = np.deg2rad(elevation_deg)
    poses = []
    for k in range(n_views):
        az = np.deg2rad(azimuth0_deg + 360.0 * k / n_views)
        eye = t + distance_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                         np.sin(el)])
        poses.append(look_at(eye, t))
    return poses


def box_mesh(extent: Sequence[float]) -> o3d.geometry.TriangleMesh:
    """A box mesh centred at its origin."""
    e = np.asarray(extent, dtype=float)
    mesh = o3d.geometry.TriangleMesh.create_box(*e)
    mesh.translate(-e / 2.0)
    return mesh


def render_view(scene: o3d.t.geometry.RaycastingScene, camera: PinholeCamera,
                T_world_camera: np.ndarray, noise: DepthNoise,
                rng: np.random.Generator) -> np.ndarray:
    """One organized (H, W, 3) world-frame view with noise; NaN where there is no depth."""
    T_cam_world = np.linalg.inv(T_world_camera)
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(camera.intrinsic_matrix, o3d.core.float64),
        o3d.core.Tensor(T_cam_world, o3d.core.float64), camera.width, camera.height)
    hit = scene.cast_rays(rays)
    r = rays.numpy().astype(float)
    t = hit["t_hit"].numpy().astype(float)
    n = hit["primitive_normals"].numpy().astype(float)
    origin, d = r[..., :3], r[..., 3:]
    valid = np.isfinite(t)
    t = np.where(valid, t, 0.0)
    axis = T_world_camera[:3, 2]
    z = t * (d @ axis)
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    cos_inc = np.abs(np.sum(dn * n, axis=-1))
    valid &= cos_inc >= np.cos(np.deg2rad(noise.max_incidence_deg))
    valid &= rng.random(z.shape) >= noise.dropout
    scale = (z / noise.reference_depth_m) ** 2
    z_noisy = z + rng.normal(0.0, 1.0, z.shape) * noise.sigma_m * scale
    if noise.quantization_m > 0.0:
        step = noise.quantization_m * np.maximum(scale, 1e-12)
        z_noisy = np.round(z_noisy / step) * step
    valid &= z > 0.0
    pts = origin + d * (t * np.divide(z_noisy, z, out=np.zeros_like(z), where=z > 0))[..., None]
    if noise.extrinsic_sigma_m > 0.0 or noise.extrinsic_sigma_deg > 0.0:
        delta = np.eye(4)
        delta[:3, :3] = Rotation.from_rotvec(
            rng.normal(0.0, np.deg2rad(noise.extrinsic_sigma_deg), 3)).as_matrix()
        delta[:3, 3] = rng.normal(0.0, noise.extrinsic_sigma_m, 3)
        E = T_world_camera @ delta @ T_cam_world
        pts = pts @ E[:3, :3].T + E[:3, 3]
    pts[~valid] = np.nan
    return pts


@dataclass
class SyntheticScan:
    """A fused multi-view scan with its ground truth."""

    points: np.ndarray
    views: list[np.ndarray]
    camera_poses: list[np.ndarray]
    T_world_object: np.ndarray
    finger_boxes: list[Box] = field(default_factory=list)
    T_world_hand: np.ndarray | None = None


def scan_scene(parts: Sequence[tuple[o3d.geometry.TriangleMesh, np.ndarray]],
               camera_poses: Sequence[np.ndarray], rng: np.random.Generator, *,
               camera: PinholeCamera | None = None,
               noise: DepthNoise | None = None) -> list[np.ndarray]:
    """Ray-cast meshes placed at T_world_mesh from every camera; one organized view each."""
    camera = PinholeCamera() if camera is None else camera
    noise = DepthNoise() if noise is None else noise
    scene = o3d.t.geometry.RaycastingScene()
    for mesh, T in parts:
        m = o3d.geometry.TriangleMesh(mesh)
        m.transform(np.asarray(T, dtype=float))
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    return [render_view(scene, camera, Tc, noise, rng) for Tc in camera_poses]


def _fuse(views: list[np.ndarray]) -> np.ndarray:
    return np.concatenate([v.reshape(-1, 3) for v in views])


def cube_on_table_scan(rng: np.random.Generator, *, size_m: float = 0.05, n_views: int = 4,
                       xy_range_m: float = 0.05, platform: bool = False,
                       camera: PinholeCamera | None = None, noise: DepthNoise | None = None,
                       distance_m: float = 0.7, elevation_deg: float = 45.0) -> SyntheticScan:
    """A cube resting on the table top (z = 0) at a random position and yaw.

    With ``platform`` the cube sits on a raised 0.1 m platform whose straight edge runs along
    world y, 0.1 m from the cube, as in paper 000's cell.
    """
    yaw = rng.uniform(-np.pi, np.pi)
    xy = rng.uniform(-xy_range_m, xy_range_m, 2)
    flip = Rotation.create_group("O")[int(rng.integers(24))]
    base = 0.1 if platform else 0.0
    T_obj = np.eye(4)
    T_obj[:3, :3] = (Rotation.from_euler("z", yaw) * flip).as_matrix()
    T_obj[:3, 3] = [xy[0], xy[1], base + size_m / 2.0]
    T_table = np.eye(4)
    T_table[2, 3] = -TABLE_EXTENT_M[2] / 2.0
    parts = [(box_mesh(size_m * np.ones(3)), T_obj), (box_mesh(TABLE_EXTENT_M), T_table)]
    if platform:
        T_plat = np.eye(4)
        T_plat[:3, 3] = [xy[0] - 0.075, 0.0, base / 2.0]
        parts.append((box_mesh([0.35, 0.4, base]), T_plat))
    cams = ring_of_cameras(n_views, T_obj[:3, 3], distance_m=distance_m,
                           elevation_deg=elevation_deg)
    views = scan_scene(parts, cams, rng, camera=camera, noise=noise)
    return SyntheticScan(_fuse(views), views, cams, T_obj)


FINGER_EXTENT_M = (0.02, 0.01, 0.05)
PALM_EXTENT_M = (0.06, 0.2, 0.05)


def cube_in_hand_scan(rng: np.random.Generator, *, size_m: float = 0.05, n_views: int = 4,
                      height_m: float = 0.3, max_offset_m: float = 0.01,
                      tilt_rad: float = 0.0, camera: PinholeCamera | None = None,
                      noise: DepthNoise | None = None, distance_m: float = 0.7,
                      elevation_deg: float = 10.0) -> SyntheticScan:
    """A cube held between two box fingers of a downward-pointing hand above the table.

    The hand frame follows regrasp_cell.perception.state (y closing, z approach). The cube has a
    random in-plane angle and offset in the finger plane; ``tilt_rad`` tilts it out of plane
    about hand x. ``finger_boxes`` holds the two fingers and the palm.
    """
    yaw = rng.uniform(-np.pi, np.pi)
    T_hand = np.eye(4)
    T_hand[:3, :3] = (Rotation.from_euler("z", yaw) * Rotation.from_euler("x", np.pi)).as_matrix()
    T_hand[:3, 3] = [*rng.uniform(-0.05, 0.05, 2), height_m]
    theta = rng.uniform(-np.pi / 4, np.pi / 4)
    T_hc = np.eye(4)
    T_hc[:3, :3] = (Rotation.from_euler("x", tilt_rad) * Rotation.from_euler("y", theta)
                    * Rotation.create_group("O")[int(rng.integers(24))]).as_matrix()
    off = rng.uniform(-max_offset_m, max_offset_m, 2)
    T_hc[:3, 3] = [off[0], 0.0, off[1]]
    T_obj = T_hand @ T_hc
    # fingers touch the cube's extent along the closing axis (wider apart when it is tilted)
    half = float(np.abs(T_hc[1, :3]).sum() * size_m / 2.0)
    boxes = []
    for sign in (-1.0, 1.0):
        T_f = np.eye(4)
        T_f[:3, 3] = [0.0, sign * (half + FINGER_EXTENT_M[1] / 2.0), 0.0]
        boxes.append(Box.from_pose(T_hand @ T_f, FINGER_EXTENT_M))
    T_p = np.eye(4)
    T_p[:3, 3] = [0.0, 0.0, -(0.05 + PALM_EXTENT_M[2] / 2.0)]
    boxes.append(Box.from_pose(T_hand @ T_p, PALM_EXTENT_M))
    T_table = np.eye(4)
    T_table[2, 3] = -TABLE_EXTENT_M[2] / 2.0
    parts = [(box_mesh(size_m * np.ones(3)), T_obj), (box_mesh(TABLE_EXTENT_M), T_table)]
    parts += [(box_mesh(b.extent), b.T_world_box) for b in boxes]
    cams = ring_of_cameras(n_views, T_obj[:3, 3], distance_m=distance_m,
                           elevation_deg=elevation_deg)
    views = scan_scene(parts, cams, rng, camera=camera, noise=noise)
    return SyntheticScan(_fuse(views), views, cams, T_obj, boxes, T_hand)
