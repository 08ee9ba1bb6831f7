"""Procedural meshes for the object catalog: compounds of convex parts (core, no ROS).

An object is a list of convex :class:`Part` s (boxes, cylinders, spheres and convex hulls of
point sets) in the object frame, SI units (m). The same parts give the pybullet collision shapes
(primitives, or convex-hull ``.obj`` files for hull parts), the triangle mesh a camera model or an
ICP model samples, and the mass properties (uniform density).
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

_IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)
CYLINDER_SEGMENTS = 48
SPHERE_POINTS = 400


@dataclass(frozen=True)
class Part:
    """One convex piece of an object, placed in the object frame.

    kind: "box" (size = half extents x, y, z), "cylinder" (size = radius, length along local z),
    "sphere" (size = radius,) or "hull" (``points`` = local vertices, size unused).
    """

    kind: str
    size: tuple[float, ...] = ()
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation_xyzw: tuple[float, float, float, float] = _IDENTITY_XYZW
    points: tuple[tuple[float, float, float], ...] = field(default=(), repr=False)

    def local_vertices(self) -> np.ndarray:
        """Vertices of the part's polyhedral approximation in the part frame (m)."""
        if self.kind == "box":
            hx, hy, hz = self.size
            s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
            return s * np.array([hx, hy, hz])
        if self.kind == "cylinder":
            r, length = self.size
            ring = _circle(r, CYLINDER_SEGMENTS)
            return np.vstack([np.c_[ring, np.full(len(ring), -length / 2)],
                              np.c_[ring, np.full(len(ring), length / 2)]])
        if self.kind == "sphere":
            return self.size[0] * fibonacci_sphere(SPHERE_POINTS)
        if self.kind == "hull":
            return np.asarray(self.points, dtype=float)
        raise ValueError(f"part kind must be box, cylinder, sphere or hull, got {self.kind!r}")

    def vertices(self) -> np.ndarray:
        """Vertices in the object frame (m)."""
        R = Rotation.from_quat(self.orientation_xyzw).as_matrix()
        return self.local_vertices() @ R.T + np.asarray(self.position, float)

    def scaled(self, s: float) -> Part:
        """The part scaled uniformly about the object origin."""
        pts = tuple(tuple(float(c) * s for c in p) for p in self.points)
        return replace(self, size=tuple(float(c) * s for c in self.size),
                       position=tuple(float(c) * s for c in self.position), points=pts)

    def shifted(self, offset: Sequence[float]) -> Part:
        """The part translated by ``offset`` (object frame)."""
        return replace(self, position=tuple(float(a + b) for a, b in zip(self.position, offset,
                                                                         strict=True)))


def _circle(r: float, n: int) -> np.ndarray:
    # Polygon circumscribing the circle so the mesh never lies inside the primitive cylinder.
    a = 2 * np.pi * np.arange(n) / n
    rc = r / math.cos(math.pi / n)
    return np.c_[rc * np.cos(a), rc * np.sin(a)]


def fibonacci_sphere(n: int) -> np.ndarray:
    """n nearly uniform unit vectors (Fibonacci lattice) including both poles."""
    i = np.arange(n)
    z = 1 - 2 * i / (n - 1)
    rho = np.sqrt(np.clip(1 - z * z, 0, None))
    phi = i * math.pi * (3 - math.sqrt(5))
    return np.c_[rho * np.cos(phi), rho * np.sin(phi), z]


def box(hx: float, hy: float, hz: float, position=(0.0, 0.0, 0.0),
        orientation_xyzw=_IDENTITY_XYZW) -> Part:
    """Box with half extents (m)."""
    return Part("box", (hx, hy, hz), tuple(map(float, position)), tuple(orientation_xyzw))


def cylinder(radius: float, length: float, position=(0.0, 0.0, 0.0),
             orientation_xyzw=_IDENTITY_XYZW) -> Part:
    """Cylinder along its local z axis (m)."""
    return Part("cylinder", (radius, length), tuple(map(float, position)), tuple(orientation_xyzw))


def sphere(radius: float, position=(0.0, 0.0, 0.0)) -> Part:
    """Sphere (m)."""
    return Part("sphere", (radius,), tuple(map(float, position)))


def hull(points: np.ndarray, position=(0.0, 0.0, 0.0), orientation_xyzw=_IDENTITY_XYZW) -> Part:
    """Convex hull of a point set (m); only the hull's vertices are kept."""
    pts = np.asarray(points, float)
    h = ConvexHull(pts)
    kept = tuple(tuple(map(float, pts[i])) for i in h.vertices)
    return Part("hull", (), tuple(map(float, position)), tuple(orientation_xyzw), kept)


def frustum(r0: float, r1: float, z0: float, z1: float, n: int = CYLINDER_SEGMENTS,
            center=(0.0, 0.0), ry0: float | None = None, ry1: float | None = None) -> Part:
    """Truncated (elliptic) cone along z from radius r0 at z0 to r1 at z1, as a hull."""
    a = 2 * np.pi * np.arange(n) / n
    k = 1 / math.cos(math.pi / n)
    ry0 = r0 if ry0 is None else ry0
    ry1 = r1 if ry1 is None else ry1
    lo = np.c_[k * r0 * np.cos(a), k * ry0 * np.sin(a), np.full(n, z0)]
    hi = np.c_[k * r1 * np.cos(a), k * ry1 * np.sin(a), np.full(n, z1)]
    return hull(np.vstack([lo, hi]), position=(center[0], center[1], 0.0))


def ring_of_boxes(r_out: float, wall: float, z0: float, z1: float, n: int = 24,
                  center=(0.0, 0.0)) -> list[Part]:
    """Thin cylindrical wall (outer radius r_out) made of n overlapping vertical staves."""
    parts = []
    half_w = r_out * math.tan(math.pi / n)
    for i in range(n):
        a = 2 * math.pi * i / n
        rc = r_out - wall / 2
        q = Rotation.from_euler("z", a).as_quat()
        parts.append(box(wall / 2, half_w, (z1 - z0) / 2,
                         (center[0] + rc * math.cos(a), center[1] + rc * math.sin(a),
                          (z0 + z1) / 2), q))
    return parts


def arc_of_boxes(radius: float, half_thick: float, half_width: float, a0: float, a1: float,
                 n: int, *, plane: str = "xz", center=(0.0, 0.0, 0.0)) -> list[Part]:
    """A bar bent along a circular arc (angles a0..a1 rad) as n boxes, in plane "xz" or "yz"."""
    parts = []
    da = (a1 - a0) / n
    half_len = radius * math.tan(abs(da) / 2) + half_thick * abs(math.tan(da / 2))
    for i in range(n):
        a = a0 + (i + 0.5) * da
        u, w = radius * math.cos(a), radius * math.sin(a)
        if plane == "xz":
            pos = (center[0] + u, center[1], center[2] + w)
            # box x = radial thickness, z = along the arc, y = width
            q = Rotation.from_euler("y", -a).as_quat()
            parts.append(box(half_thick, half_width, half_len, pos, q))
        elif plane == "yz":
            pos = (center[0], center[1] + u, center[2] + w)
            q = Rotation.from_euler("x", a).as_quat()
            parts.append(box(half_width, half_thick, half_len, pos, q))
        else:
            raise ValueError(f"plane must be 'xz' or 'yz', got {plane!r}")
    return parts


@dataclass(frozen=True)
class _HullData:
    vertices: np.ndarray  # (k, 3) object frame
    triangles: np.ndarray  # (m, 3) outward-oriented
    equations: np.ndarray  # (f, 4) outward normal n, offset d: n.x + d <= 0 inside


def _hull_data(part: Part) -> _HullData:
    v = part.vertices()
    h = ConvexHull(v)
    tri = h.simplices.copy()
    n = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    flip = np.einsum("ij,ij->i", n, h.equations[:, :3]) < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    used, inv = np.unique(tri, return_inverse=True)
    return _HullData(v[used], inv.reshape(-1, 3), h.equations)


def parts_mesh(parts: Sequence[Part]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated triangle meshes of the parts (m), triangles outward-oriented per part."""
    verts, tris, off = [], [], 0
    for part in parts:
        d = _hull_data(part)
        verts.append(d.vertices)
        tris.append(d.triangles + off)
        off += len(d.vertices)
    return np.vstack(verts), np.vstack(tris).astype(np.int64)


def mesh_mass_properties(vertices: np.ndarray, triangles: np.ndarray
                         ) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume, centroid and second-moment matrix int x x^T dV of a closed oriented mesh.

    Hand-written (signed tetrahedra from the origin): no installed library gives the inertia of
    a polyhedron (open3d gives its volume only).
    """
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    vol6 = np.einsum("ij,ij->i", a, np.cross(b, c))
    volume = vol6.sum() / 6
    centroid = ((a + b + c) * vol6[:, None]).sum(0) / 24 / volume
    s = a + b + c
    outer = (np.einsum("ni,nj->nij", a, a) + np.einsum("ni,nj->nij", b, b)
             + np.einsum("ni,nj->nij", c, c) + np.einsum("ni,nj->nij", s, s))
    second = (outer * vol6[:, None, None]).sum(0) / 120
    return float(volume), centroid, second


def compound_mass_properties(parts: Sequence[Part], mass_kg: float
                             ) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre of mass and inertia tensor (about the COM, object axes) at uniform density.

    Returns (com (3,), inertia (3, 3) kg m^2, total volume m^3). Overlaps between parts are
    counted twice; the parts of the catalog overlap only at small joints.
    """
    vols, cents, seconds = [], [], []
    for part in parts:
        d = _hull_data(part)
        vol, cen, sec = mesh_mass_properties(d.vertices, d.triangles)
        vols.append(vol)
        cents.append(cen)
        seconds.append(sec)
    vols_a = np.array(vols)
    total = vols_a.sum()
    rho = mass_kg / total
    com = (np.array(cents) * vols_a[:, None]).sum(0) / total
    second = rho * np.sum(seconds, axis=0) - mass_kg * np.outer(com, com)
    inertia = np.trace(second) * np.eye(3) - second
    return com, inertia, float(total)


def sample_parts_surface(parts: Sequence[Part], n: int, rng: np.random.Generator,
                         hidden_tol_m: float = 5e-4, probe_m: float = 1e-3
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform samples of the compound's outer surface with outward normals.

    Samples that fall inside another part (faces hidden where parts overlap) are dropped,
    so the cloud is what a sensor could see. numpy sampling so the caller's rng controls it.
    """
    datas = [_hull_data(p) for p in parts]
    tri_pts, tri_n, owner = [], [], []
    for k, d in enumerate(datas):
        v = d.vertices[d.triangles]
        nrm = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        tri_pts.append(v)
        tri_n.append(nrm)
        owner.append(np.full(len(v), k))
    tris = np.concatenate(tri_pts)
    normals = np.concatenate(tri_n)
    owners = np.concatenate(owner)
    areas = 0.5 * np.linalg.norm(normals, axis=1)
    unit = normals / np.maximum(2 * areas, 1e-300)[:, None]
    prob = areas / areas.sum()
    got_p, got_n, have = [], [], 0
    for _ in range(50):
        m = max(2 * (n - have), 64)
        idx = rng.choice(len(tris), size=m, p=prob)
        r1 = np.sqrt(rng.random(m))
        r2 = rng.random(m)
        t = tris[idx]
        pts = ((1 - r1)[:, None] * t[:, 0] + (r1 * (1 - r2))[:, None] * t[:, 1]
               + (r1 * r2)[:, None] * t[:, 2])
        nrm_s = unit[idx]
        probe = pts + probe_m * nrm_s
        keep = np.ones(m, bool)
        for k, d in enumerate(datas):
            others = np.flatnonzero(owners[idx] != k)
            if len(others) == 0:
                continue
            A, b = d.equations[:, :3], d.equations[:, 3]
            depth = (pts[others] @ A.T + b).max(axis=1)
            depth_probe = (probe[others] @ A.T + b).max(axis=1)
            # hidden: inside another part, or facing into one (coincident or buried faces)
            keep[others[(depth < -hidden_tol_m) | (depth_probe < 0)]] = False
        got_p.append(pts[keep])
        got_n.append(nrm_s[keep])
        have += int(keep.sum())
        if have >= n:
            break
    P = np.concatenate(got_p)[:n]
    N = np.concatenate(got_n)[:n]
    if len(P) < n:
        raise ValueError(f"could not sample n={n} visible surface points")
    return P, N


def write_obj(parts: Sequence[Part], cache_dir: str | None = None) -> str:
    """Write parts (object frame) to an .obj file with one ``o`` group per part.

    pybullet loads a multi-group .obj collision mesh as a compound of convex hulls, one per
    group. The file name is a content hash, so repeated builds reuse it and pybullet's mesh
    cache can never serve stale geometry.
    """
    lines, off = [], 0
    for k, part in enumerate(parts):
        d = _hull_data(part)
        lines.append(f"o part{k}")
        lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in d.vertices]
        lines += [f"f {a + off + 1} {b + off + 1} {c + off + 1}" for a, b, c in d.triangles]
        off += len(d.vertices)
    text = "\n".join(lines) + "\n"
    key = hashlib.sha1(text.encode()).hexdigest()[:20]
    folder = cache_dir or os.path.join(tempfile.gettempdir(), f"regrasp_cell_meshes_{os.getuid()}")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"{key}.obj")
    if not os.path.exists(path):
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    return path
