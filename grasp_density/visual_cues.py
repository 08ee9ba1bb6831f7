"""Initial grasp densities from 3-D edge segments of a point cloud (paper 001, section 4.3).

The paper builds initial densities from ECV descriptors: short 3-D edge segments with a
position and a tangent direction (R^3 x S^2), reconstructed from stereo and accumulated over
several views. Here the analogue is computed from an object's accumulated point cloud with
outward normals (mm):

1. ``detect_edge_points``: per point, the neighbourhood (radius r) normal tensor
   M = mean(n_j n_j^T) with eigenvalues l1 >= l2 >= l3.
   - sharp crease (normal discontinuity): l2 >= crease_threshold, l3 < corner_threshold; the
     tangent is M's eigenvector of l3, the direction orthogonal to all neighbouring normals;
   - corner: l3 >= corner_threshold (no single tangent; not used);
   - boundary of the sampled surface (depth discontinuity, open rim, rim of a thin part): the
     neighbours' centroid, projected on the local tangent plane, lies more than
     boundary_threshold * r from the point (0.42 r for a straight border of a uniform disk);
     tangent = n x offset;
   - thin part: neighbouring normals cancel (|mean n| < thin_threshold): opposite sides of a
     thin part (plate, rod, handle) lie within r. Such edge points keep their tangent (a rod
     is a crease along its axis); their outward direction is not defined by the normals.
2. ``segment_edges``: DBSCAN (scikit-learn) on positions and tangents jointly (the tangent
   enters as t t^T so that t and -t agree), giving one cluster per edge; each edge is cut
   into short segments (recursive median bisection along its spread, pieces of at most
   ``segment_length_mm``), each with a centre, a tangent (principal direction of its points'
   t t^T) and an outward direction.
3. ``grasps_from_segments``: for each segment, grasps whose fingers close across the edge
   (Fig. 9): approach z = -(cos phi a + sin phi b), with a the segment's outward direction and
   b = t x a, closing y = t x z, x = y x z = -t; phi, the third orientation parameter, is
   uniform (in [-pi, pi) by default, as in the paper; ``phi_range`` can restrict it to
   approaches from outside the object). phi = 0 approaches against the outward direction,
   i.e. from outside along the bisector of the two faces of a crease. Grasp positions are
   uniform along the segment. Frames follow ``grasp_density.quaternion`` (Panda TCP: z
   approach, y closing).
4. ``initial_density``: all of the above, returning the SE3Density h.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

from grasp_density import quaternion as quat
from grasp_density.errors import GraspDensityError, bad_field
from grasp_density.se3_density import SE3Density

CREASE = 0
BOUNDARY = 1
THIN = 2
KIND_NAMES = ("crease", "boundary", "thin")


@dataclass(frozen=True)
class EdgePoints:
    """Cloud points on edges: positions (k, 3) mm, unit tangents and outward directions."""

    positions: NDArray[np.float64]
    tangents: NDArray[np.float64]
    outward: NDArray[np.float64]
    kinds: NDArray[np.int8]
    cloud_points: NDArray[np.float64] | None = None
    cloud_normals: NDArray[np.float64] | None = None
    radius_mm: float = 8.0


@dataclass(frozen=True)
class EdgeSegments:
    """Short edge segments (the ECV analogue) and the edges (clusters) they belong to.

    centres (k, 3) mm; tangents, outward (k, 3) unit; lengths (k,) mm; edge_ids (k,);
    kinds (k,) majority kind; and per edge: edge_centres, edge_tangents, edge_lengths.
    """

    centres: NDArray[np.float64]
    tangents: NDArray[np.float64]
    outward: NDArray[np.float64]
    lengths: NDArray[np.float64]
    edge_ids: NDArray[np.intp]
    kinds: NDArray[np.int8]
    edge_centres: NDArray[np.float64]
    edge_tangents: NDArray[np.float64]
    edge_lengths: NDArray[np.float64]

    @property
    def n_edges(self) -> int:
        return int(self.edge_centres.shape[0])


def _validate_cloud(points: ArrayLike, normals: ArrayLike | None) -> tuple[NDArray, NDArray]:
    if hasattr(points, "has_normals") and hasattr(points, "points"):  # an open3d PointCloud
        if normals is None and points.has_normals():
            normals = np.asarray(points.normals)
        points = np.asarray(points.points)
    p = quat.as_positions(points, "points")
    if p.shape[0] < 10:
        raise bad_field("points", "needs at least 10 points", p)
    if normals is None:
        return p, estimate_outward_normals(p)
    n = np.asarray(normals, dtype=np.float64)
    if n.shape != p.shape:
        raise bad_field("normals", f"must have shape {p.shape} like points", n)
    if not np.all(np.isfinite(n)):
        raise bad_field("normals", "contains non-finite values", n)
    norm = np.linalg.norm(n, axis=1)
    if np.any(norm < 1e-9):
        raise bad_field("normals", f"zero-length normal at row {int(np.argmin(norm))}", n)
    return p, n / norm[:, None]


def estimate_outward_normals(points: ArrayLike, radius_mm: float = 6.0) -> NDArray[np.float64]:
    """Normals by Open3D (PCA in a radius), oriented away from the cloud's centroid.

    Orienting away from the centroid is right for convex-ish objects; give normals from the
    views (oriented towards the cameras) for others.
    """
    import open3d as o3d

    p = quat.as_positions(points, "points")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_mm, max_nn=60))
    n = np.asarray(pc.normals).copy()
    flip = np.sum(n * (p - p.mean(axis=0)), axis=1) < 0
    n[flip] *= -1.0
    return n


def voxel_centroids(points: ArrayLike, voxel_mm: float) -> NDArray[np.float64]:
    """Centroids of the occupied voxels of a cloud (Open3D voxel_down_sample), mm."""
    import open3d as o3d

    p = quat.as_positions(points, "points")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    return np.asarray(cloud.voxel_down_sample(float(voxel_mm)).points)


NEIGHBOUR_PAIRS_PER_BLOCK = 1 << 20
"""Neighbour pairs `_ball_sums` holds at a time: its memory is this plus O(n)."""

_UPPER = [(a, b) for a in range(3) for b in range(a, 3)]
"""The six (row, column) terms of a symmetric 3 x 3 matrix."""


def _ball_sums(p: NDArray, values: NDArray, radius: float) -> tuple[NDArray, NDArray]:
    """Per point: how many points lie within radius (itself included) and the sums of their
    rows of `values` (n, m).

    The neighbour lists are taken in blocks of about NEIGHBOUR_PAIRS_PER_BLOCK pairs (sizes
    from the neighbour counts), so memory stays linear in the cloud size however dense the
    cloud is (all pairs at once, cKDTree.query_pairs, grew with n^2: 4.9 GB at 100 k points).
    """
    tree = cKDTree(p)
    size = p.shape[0]
    count = tree.query_ball_point(p, radius, return_length=True).astype(np.intp)
    sums = np.zeros((size, values.shape[1]))
    cumulative = np.cumsum(count)
    start = 0
    while start < size:
        before = cumulative[start - 1] if start else 0
        stop = max(start + 1, int(np.searchsorted(
            cumulative, before + NEIGHBOUR_PAIRS_PER_BLOCK, side="right")))
        lists = tree.query_ball_point(p[start:stop], radius)
        i = np.repeat(np.arange(stop - start), count[start:stop])
        j = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.intp, count=i.size)
        for column in range(values.shape[1]):
            sums[start:stop, column] = np.bincount(i, weights=values[j, column],
                                                   minlength=stop - start)
        start = stop
    return count.astype(np.float64), sums


def _symmetric(terms: NDArray) -> NDArray:
    """(n, 3, 3) matrices from their six _UPPER terms (n, 6)."""
    out = np.empty((terms.shape[0], 3, 3))
    for column, (a, b) in enumerate(_UPPER):
        out[:, a, b] = out[:, b, a] = terms[:, column]
    return out


def _neighbour_sums(p: NDArray, n: NDArray, radius: float) -> tuple[NDArray, ...]:
    """Per point (self included): count, sum n n^T (6 terms), sum n, sum p within radius."""
    outer = np.stack([n[:, a] * n[:, b] for a, b in _UPPER], axis=1)
    count, sums = _ball_sums(p, np.hstack([outer, n, p]), radius)
    return count, _symmetric(sums[:, :6]), sums[:, 6:9], sums[:, 9:12]


def detect_edge_points(
    points: ArrayLike,
    normals: ArrayLike | None = None,
    *,
    radius_mm: float = 8.0,
    crease_threshold: float = 0.12,
    corner_threshold: float = 0.06,
    boundary_threshold: float = 0.25,
    thin_threshold: float = 0.3,
    coherence_threshold: float = 0.85,
    min_neighbours: int = 8,
) -> EdgePoints:
    """Edge points of an accumulated cloud with outward normals (see module docstring).

    points: (n, 3) in mm (multiply metre clouds by 1000) or an open3d PointCloud in mm;
    normals: (n, 3) outward, or None to estimate them (``estimate_outward_normals``). The
    radius should span several point spacings (spacing <= radius / 3).
    """
    for name, value in (
        ("radius_mm", radius_mm),
        ("crease_threshold", crease_threshold),
        ("corner_threshold", corner_threshold),
        ("boundary_threshold", boundary_threshold),
        ("thin_threshold", thin_threshold),
        ("coherence_threshold", coherence_threshold),
    ):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise bad_field(name, "must be a positive finite number", value)
    p, n = _validate_cloud(points, normals)
    count, nn, n_sum, p_sum = _neighbour_sums(p, n, radius_mm)
    M = nn / count[:, None, None]
    lam, vec = np.linalg.eigh(M)  # ascending: lam[:, 0] = l3, lam[:, 2] = l1
    l3, l2 = lam[:, 0], lam[:, 1]
    enough = count >= min_neighbours
    mean_n = n_sum / count[:, None]
    thin = np.linalg.norm(mean_n, axis=1) < thin_threshold

    crease = enough & (l2 >= crease_threshold) & (l3 < corner_threshold)
    t_crease = vec[:, :, 0]

    n0 = vec[:, :, 2]
    offset = p_sum / count[:, None] - p
    offset -= np.sum(offset * n0, axis=1, keepdims=True) * n0
    off_len = np.linalg.norm(offset, axis=1)
    boundary = enough & ~crease & (l2 < crease_threshold) & (
        off_len > boundary_threshold * radius_mm
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        o_dir = offset / off_len[:, None]
    t_boundary = np.cross(n0, o_dir)

    keep = crease | boundary
    tangents = np.where(crease[:, None], t_crease, t_boundary)[keep]
    outward_c = mean_n - np.sum(mean_n * t_crease, axis=1, keepdims=True) * t_crease
    outward = np.where(crease[:, None], outward_c, -o_dir)[keep]
    kinds = np.where(crease, CREASE, BOUNDARY).astype(np.int8)
    kinds[thin] = THIN
    kinds = kinds[keep]
    # thin parts: the normals cancel, the outward direction is M's middle eigenvector
    weak = np.linalg.norm(outward, axis=1) < thin_threshold
    outward[weak] = vec[keep][weak][:, :, 1]
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    outward -= np.sum(outward * tangents, axis=1, keepdims=True) * tangents
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    pos = p[keep]
    coherent = _tangent_coherence(pos, tangents, radius_mm) >= coherence_threshold
    return EdgePoints(
        pos[coherent], tangents[coherent], outward[coherent], kinds[coherent], p, n,
        float(radius_mm),
    )


def _tangent_coherence(pos: NDArray, t: NDArray, radius: float) -> NDArray[np.float64]:
    """Largest eigenvalue of mean t_j t_j^T over the edge points within radius (1 = straight).

    Low at corners, where edges of different directions meet (the tangents turn there).
    """
    if pos.shape[0] == 0:
        return np.zeros(0)
    outer = np.stack([t[:, a] * t[:, b] for a, b in _UPPER], axis=1)
    count, sums = _ball_sums(pos, outer, radius)
    return np.linalg.eigvalsh(_symmetric(sums / count[:, None]))[:, 2]


def _tangent_features(t: NDArray) -> NDArray:
    """Six components of t t^T scaled so their Euclidean distance is the Frobenius norm."""
    r2 = math.sqrt(2.0)
    return np.stack(
        [t[:, 0] ** 2, t[:, 1] ** 2, t[:, 2] ** 2,
         r2 * t[:, 0] * t[:, 1], r2 * t[:, 0] * t[:, 2], r2 * t[:, 1] * t[:, 2]],
        axis=1,
    )


def _principal_direction(t: NDArray) -> NDArray:
    """Principal eigenvector of mean t t^T (sign-invariant mean direction), unit."""
    _, vec = np.linalg.eigh(t.T @ t / t.shape[0])
    return vec[:, 2]


def _split_along(pos: NDArray, length: float) -> list[NDArray[np.intp]]:
    """Index sets of pieces no longer than ``length`` along their main spread.

    Recursive bisection at the median across the principal axis of the positions: the cuts
    fall across a (thin, possibly curved) edge, never along it.
    """
    out: list[NDArray[np.intp]] = []
    stack = [np.arange(pos.shape[0])]
    while stack:
        idx = stack.pop()
        x = pos[idx] - pos[idx].mean(axis=0)
        if idx.size < 6:
            out.append(idx)
            continue
        _, _, vt = np.linalg.svd(x, full_matrices=False)
        s = x @ vt[0]
        if s.max() - s.min() <= length:
            out.append(idx)
            continue
        cut = np.median(s)
        stack.extend([idx[s <= cut], idx[s > cut]])
    return out


def _cylinder_mean_normal(
    edges: EdgePoints, tree: cKDTree | None, centre: NDArray, t: NDArray, length: float
) -> NDArray[np.float64] | None:
    """Bisector of the cloud normals within radius r of the segment's line (the faces meeting
    at a crease). None where normals oppose (thin parts) or no cloud is attached.
    """
    if tree is None or edges.cloud_normals is None:
        return None
    r = edges.radius_mm
    idx = np.asarray(tree.query_ball_point(centre, 0.5 * length + r), dtype=np.intp)
    if idx.size == 0:
        return None
    rel = edges.cloud_points[idx] - centre
    along = rel @ t
    perp = np.linalg.norm(rel - along[:, None] * t, axis=1)
    inside = (perp <= r) & (np.abs(along) <= 0.5 * length)
    if not np.any(inside):
        return None
    nrm = edges.cloud_normals[idx[inside]]
    nrm = nrm - np.outer(nrm @ t, t)
    m = nrm.mean(axis=0)
    if np.linalg.norm(m) < 1e-6:
        return None
    u = m / np.linalg.norm(m)
    if np.mean(nrm @ u < -0.5) > 0.1:  # opposing sides of a thin part
        return None
    v = np.cross(t, u)
    ang = np.arctan2(nrm @ v, nrm @ u)
    # the faces' angles span [lo, hi]; their bisector does not depend on how many points
    # each face happens to have (a plain mean leans towards the better sampled face)
    lo, hi = np.percentile(ang, [10.0, 90.0])
    mid = 0.5 * (lo + hi)
    return math.cos(mid) * u + math.sin(mid) * v


def segment_edges(
    edges: EdgePoints,
    *,
    cluster_eps_mm: float = 6.0,
    angle_tolerance_rad: float = math.radians(20.0),
    segment_length_mm: float = 20.0,
    min_points: int = 6,
) -> EdgeSegments:
    """Group edge points into edges (DBSCAN) and cut the edges into short segments."""
    for name, value in (
        ("cluster_eps_mm", cluster_eps_mm),
        ("angle_tolerance_rad", angle_tolerance_rad),
        ("segment_length_mm", segment_length_mm),
    ):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise bad_field(name, "must be a positive finite number", value)
    if edges.positions.shape[0] < min_points:
        raise GraspDensityError(f"only {edges.positions.shape[0]} edge points: no edges")
    beta = 1.0 / (math.sqrt(2.0) * math.sin(angle_tolerance_rad))
    feats = np.hstack([edges.positions / cluster_eps_mm, beta * _tangent_features(edges.tangents)])
    labels = DBSCAN(eps=1.0, min_samples=min_points).fit(feats).labels_
    cloud_tree = None if edges.cloud_points is None else cKDTree(edges.cloud_points)
    seg: dict[str, list] = {k: [] for k in ("c", "t", "o", "len", "id", "kind")}
    e_c, e_t, e_len = [], [], []
    for label in range(labels.max() + 1):
        members = np.flatnonzero(labels == label)
        pos = edges.positions[members]
        tan = edges.tangents[members]
        t_edge = _principal_direction(tan)
        s = (pos - pos.mean(axis=0)) @ t_edge
        edge_id = len(e_c)
        e_c.append(pos.mean(axis=0))
        e_t.append(t_edge)
        e_len.append(float(s.max() - s.min()))
        for sub in _split_along(pos, segment_length_mm):
            if sub.size < 3:
                continue
            t_seg = _principal_direction(tan[sub])
            ss = pos[sub] @ t_seg
            o = _cylinder_mean_normal(edges, cloud_tree, pos[sub].mean(axis=0), t_seg,
                                      float(ss.max() - ss.min()))
            if o is None:
                o = edges.outward[members[sub]].mean(axis=0)
            o -= (o @ t_seg) * t_seg
            if np.linalg.norm(o) < 1e-6:
                o = np.cross(t_seg, [1.0, 0.0, 0.0] if abs(t_seg[0]) < 0.9 else [0.0, 1.0, 0.0])
            seg["c"].append(pos[sub].mean(axis=0))
            seg["t"].append(t_seg)
            seg["o"].append(o / np.linalg.norm(o))
            seg["len"].append(max(float(ss.max() - ss.min()), 1e-3))
            seg["id"].append(edge_id)
            seg["kind"].append(np.bincount(edges.kinds[members[sub]]).argmax())
    if not seg["c"]:
        raise GraspDensityError("no edge cluster found")
    return EdgeSegments(
        centres=np.array(seg["c"]),
        tangents=np.array(seg["t"]),
        outward=np.array(seg["o"]),
        lengths=np.array(seg["len"]),
        edge_ids=np.array(seg["id"], dtype=np.intp),
        kinds=np.array(seg["kind"], dtype=np.int8),
        edge_centres=np.array(e_c),
        edge_tangents=np.array(e_t),
        edge_lengths=np.array(e_len),
    )


def grasps_from_segments(
    segments: EdgeSegments,
    n_grasps: int,
    *,
    rng: np.random.Generator,
    phi_range: tuple[float, float] = (-math.pi, math.pi),
    depth_mm: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """n_grasps grasps closing across the segments (Fig. 9), spread in proportion to length.

    Returns positions (n, 3) mm and quaternions (n, 4) of the grasp frame. ``depth_mm`` moves
    the grasp point along the approach, past the edge into the hand.
    """
    if isinstance(n_grasps, bool) or not isinstance(n_grasps, int) or n_grasps < 1:
        raise bad_field("n_grasps", "must be a positive integer", n_grasps)
    lo, hi = phi_range
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi <= lo + 2 * math.pi + 1e-12):
        raise bad_field("phi_range", "needs lo < hi <= lo + 2 pi", phi_range)
    p_seg = segments.lengths / segments.lengths.sum()
    k = rng.choice(p_seg.size, size=n_grasps, p=p_seg)
    t = segments.tangents[k]
    a = segments.outward[k]
    b = np.cross(t, a)
    s = (rng.random(n_grasps) - 0.5) * segments.lengths[k]
    phi = lo + (hi - lo) * rng.random(n_grasps)
    z = -(np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)
    y = np.cross(t, z)
    positions = segments.centres[k] + s[:, None] * t + depth_mm * z
    return positions, quat.grasp_from_axes(z, y)


def initial_density(
    points: ArrayLike,
    normals: ArrayLike | None = None,
    *,
    n_particles: int = 1000,
    rng: np.random.Generator,
    radius_mm: float = 8.0,
    segment_length_mm: float = 20.0,
    phi_range: tuple[float, float] = (-math.pi, math.pi),
    sigma_t_mm: float | None = None,
    sigma_r_rad: float | None = None,
    voxel_mm: float | None = None,
) -> SE3Density:
    """Initial density h (section 4.3) of an object's accumulated cloud, in the cloud's frame.

    voxel_mm: first reduce the cloud to the centroids of its occupied voxels of this size
    (normals estimated then), which caps the neighbours of a point within radius_mm and so
    the cost per point (the edge detector needs a spacing of at most radius_mm / 3).
    """
    if voxel_mm is not None:
        if not (isinstance(voxel_mm, int | float) and math.isfinite(voxel_mm) and voxel_mm > 0):
            raise bad_field("voxel_mm", "must be a positive finite number", voxel_mm)
        if normals is not None:
            raise bad_field("normals", "are estimated after voxel_mm's reduction: give none",
                            normals)
        points = voxel_centroids(points, voxel_mm)
    edges = detect_edge_points(points, normals, radius_mm=radius_mm)
    segments = segment_edges(
        edges, cluster_eps_mm=0.75 * radius_mm, segment_length_mm=segment_length_mm
    )
    p, q = grasps_from_segments(segments, n_particles, rng=rng, phi_range=phi_range)
    params = {}
    if sigma_t_mm is not None:
        params["sigma_t_mm"] = sigma_t_mm
    if sigma_r_rad is not None:
        params["sigma_r_rad"] = sigma_r_rad
    return SE3Density(**params).fit(p, q)
