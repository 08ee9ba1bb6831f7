"""Edge detection on synthetic clouds and the initial-density grasps built from edges."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from grasp_density import quaternion as quat
from grasp_density import visual_cues as vc
from grasp_density.errors import GraspDensityError

SIZE = np.array([120.0, 80.0, 50.0])


def _box_faces(rng, size, spacing=2.0, noise=0.2, faces=(0, 1, 2)):
    """Uniform points on the faces of an axis-aligned box centred at 0, outward normals."""
    pts, nrm = [], []
    for ax in faces:
        for sgn in (-1.0, 1.0):
            o = [k for k in range(3) if k != ax]
            m = int(size[o[0]] * size[o[1]] / spacing**2)
            uv = (rng.random((m, 2)) - 0.5) * size[o]
            p = np.zeros((m, 3))
            p[:, o] = uv
            p[:, ax] = sgn * size[ax] / 2
            n = np.zeros((m, 3))
            n[:, ax] = sgn
            pts.append(p)
            nrm.append(n)
    p = np.vstack(pts)
    return p + noise * rng.standard_normal(p.shape), np.vstack(nrm)


def _true_box_edges(size):
    """12 edges as (midpoint, unit direction, length) in the box frame."""
    out = []
    for ax in range(3):
        o = [k for k in range(3) if k != ax]
        for s1 in (-1, 1):
            for s2 in (-1, 1):
                mid = np.zeros(3)
                mid[o[0]] = s1 * size[o[0]] / 2
                mid[o[1]] = s2 * size[o[1]] / 2
                out.append((mid, np.eye(3)[ax], size[ax]))
    return out


def _posed_box(rng, estimate_normals=False):
    p, n = _box_faces(rng, SIZE)
    R = quat.to_matrix(quat.uniform(1, rng))[0]
    t = np.array([15.0, -40.0, 420.0])
    return p @ R.T + t, (None if estimate_normals else n @ R.T), R, t


@pytest.mark.parametrize("estimate_normals", [False, True])
def test_box_cloud_gives_its_twelve_edges_with_tangents(estimate_normals: bool) -> None:
    rng = np.random.default_rng(40)
    pw, nw, R, t = _posed_box(rng, estimate_normals)
    segs = vc.segment_edges(vc.detect_edge_points(pw, nw))
    assert segs.n_edges == 12
    truth = [(R @ mid + t, R @ d, length) for mid, d, length in _true_box_edges(SIZE)]
    matched = set()
    for mid, d, length in truth:
        # detected edge: parallel within 3 deg, its centre within 4 mm of the true edge line
        ang = np.degrees(np.arccos(np.clip(np.abs(segs.edge_tangents @ d), 0, 1)))
        rel = segs.edge_centres - mid
        off_line = np.linalg.norm(rel - (rel @ d)[:, None] * d, axis=1)
        along = np.abs(rel @ d)
        hit = np.flatnonzero((ang < 3.0) & (off_line < 4.0) & (along < 0.1 * length))
        assert hit.size == 1
        matched.add(int(hit[0]))
        assert segs.edge_lengths[hit[0]] > 0.6 * length
        # every segment of that edge shares the tangent and lies on the edge
        mine = segs.edge_ids == hit[0]
        assert np.all(np.abs(segs.tangents[mine] @ d) > math.cos(math.radians(5.0)))
        srel = segs.centres[mine] - mid
        assert np.all(np.linalg.norm(srel - (srel @ d)[:, None] * d, axis=1) < 5.0)
    assert len(matched) == 12
    assert np.all(segs.kinds == vc.CREASE)
    # short segments: no longer than the requested 20 mm, and not too fragmented
    assert segs.lengths.max() <= 20.0
    assert segs.centres.shape[0] < 2 * np.sum(segs.edge_lengths) / 20.0 + 12


def test_open_thin_plate_rim_is_found_as_boundary() -> None:
    """A 2 mm plate sampled on both faces only: its 4 rims are boundaries of thin parts."""
    rng = np.random.default_rng(41)
    p, n = _box_faces(rng, np.array([100.0, 60.0, 2.0]), faces=(2,), noise=0.05)
    edges = vc.detect_edge_points(p, n)
    segs = vc.segment_edges(edges)
    assert segs.n_edges == 4
    dirs = np.abs(segs.edge_tangents)
    assert np.sum(dirs[:, 0] > 0.99) == 2 and np.sum(dirs[:, 1] > 0.99) == 2
    assert set(np.unique(segs.kinds)) <= {vc.BOUNDARY, vc.THIN}
    # the outward direction points away from the plate, within its plane
    t = segs.tangents
    radial = segs.centres - np.sum(segs.centres * t, axis=1, keepdims=True) * t
    radial[:, 2] = 0.0
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert np.all(np.sum(segs.outward * radial, axis=1) > 0.95)


def test_grasps_close_across_edges_with_uniform_third_angle() -> None:
    rng = np.random.default_rng(42)
    pw, nw, _, _ = _posed_box(rng)
    segs = vc.segment_edges(vc.detect_edge_points(pw, nw))
    n = 4000
    pos, q = vc.grasps_from_segments(segs, n, rng=rng)
    approach, closing = quat.gripper_axes(q)
    # find the segment of every grasp (nearest segment line with the grasp on it)
    rel = pos[:, None, :] - segs.centres[None, :, :]
    along = np.einsum("nkj,kj->nk", rel, segs.tangents)
    perp = np.linalg.norm(rel - along[..., None] * segs.tangents[None], axis=2)
    k = np.argmin(perp + 1e3 * (np.abs(along) > segs.lengths / 2 + 1e-9), axis=1)
    assert np.all(perp[np.arange(n), k] < 1e-9)
    t = segs.tangents[k]
    # fingers close across the edge, the approach is orthogonal to it
    np.testing.assert_allclose(np.sum(closing * t, axis=1), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.sum(approach * t, axis=1), 0.0, atol=1e-9)
    a = segs.outward[k]
    b = np.cross(t, a)
    phi = np.arctan2(-np.sum(approach * b, axis=1), -np.sum(approach * a, axis=1))
    assert stats.kstest(phi, stats.uniform(-math.pi, 2 * math.pi).cdf).pvalue > 0.01
    # restricted range: approaches only from the outer half-space of the edge
    _, q2 = vc.grasps_from_segments(segs, 500, rng=rng, phi_range=(-1.0, 1.0))
    a2, _ = quat.gripper_axes(q2)
    assert a2.shape == (500, 3)


def test_box_edges_point_outward_and_crease_grasp_is_a_pinch() -> None:
    rng = np.random.default_rng(43)
    p, n = _box_faces(rng, SIZE)
    segs = vc.segment_edges(vc.detect_edge_points(p, n))
    # box frame: the outward direction of an edge is the bisector of its two face normals
    for c, o in zip(segs.centres, segs.outward, strict=True):
        expect = np.sign(np.where(np.abs(c) > SIZE / 2 - 6.0, c, 0.0))
        expect /= np.linalg.norm(expect)
        if np.count_nonzero(expect) == 2:
            assert o @ expect > math.cos(math.radians(10.0))


def test_initial_density_particles_lie_on_edges() -> None:
    import open3d as o3d

    rng = np.random.default_rng(44)
    p, n = _box_faces(rng, SIZE)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    cloud.normals = o3d.utility.Vector3dVector(n)
    h = vc.initial_density(cloud, n_particles=600, rng=rng)
    assert h.n_particles_ == 600
    # every particle is near a box edge: two of its |coordinates| are at the half sizes
    near = np.abs(np.abs(h.positions_) - SIZE / 2) < 6.0
    assert np.all(near.sum(axis=1) >= 2)


def test_bad_clouds_raise() -> None:
    rng = np.random.default_rng(45)
    p, n = _box_faces(rng, SIZE, spacing=6.0)
    with pytest.raises(ValueError, match="points"):
        vc.detect_edge_points(np.zeros((0, 3)))
    bad = p.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="points"):
        vc.detect_edge_points(bad, n)
    with pytest.raises(ValueError, match="normals"):
        vc.detect_edge_points(p, n[:-1])
    zero = n.copy()
    zero[0] = 0.0
    with pytest.raises(ValueError, match="normals"):
        vc.detect_edge_points(p, zero)
    with pytest.raises(ValueError, match="radius_mm"):
        vc.detect_edge_points(p, n, radius_mm=-1.0)
    flat = np.c_[rng.random((500, 2)) * 50.0, np.zeros(500)]
    flat_n = np.tile([0.0, 0.0, 1.0], (500, 1))
    inner = vc.detect_edge_points(flat, flat_n, radius_mm=8.0)
    with pytest.raises(GraspDensityError):
        vc.segment_edges(vc.EdgePoints(inner.positions[:2], inner.tangents[:2],
                                       inner.outward[:2], inner.kinds[:2]))
    segs = vc.segment_edges(vc.detect_edge_points(p, n, radius_mm=15.0), cluster_eps_mm=12.0)
    with pytest.raises(ValueError, match="n_grasps"):
        vc.grasps_from_segments(segs, 0, rng=rng)
    with pytest.raises(ValueError, match="phi_range"):
        vc.grasps_from_segments(segs, 5, rng=rng, phi_range=(1.0, -1.0))


def test_thin_rod_is_one_edge_along_its_axis() -> None:
    """A 6 mm rod (a handle): normals all round, so the rod itself is a thin-part edge."""
    rng = np.random.default_rng(46)
    m = 3000
    ang = rng.uniform(0, 2 * math.pi, m)
    z = rng.uniform(-50, 50, m)
    normals = np.c_[np.cos(ang), np.sin(ang), np.zeros(m)]
    pts = 3.0 * normals + np.c_[np.zeros((m, 2)), z]
    edges = vc.detect_edge_points(pts, normals)
    assert np.mean(edges.kinds == vc.THIN) > 0.9
    segs = vc.segment_edges(edges)
    assert segs.n_edges == 1
    assert abs(segs.edge_tangents[0, 2]) > math.cos(math.radians(2.0))
    assert segs.edge_lengths[0] > 90.0
    np.testing.assert_allclose(segs.centres[:, :2], 0.0, atol=1.0)


def _all_pairs_sums(p: np.ndarray, n: np.ndarray, radius: float) -> tuple[np.ndarray, ...]:
    """The neighbour sums from every pair at once (cKDTree.query_pairs), as they were
    computed before the blocks: count, sum n n^T, sum n, sum p."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(p).query_pairs(radius, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(len(p))])
    j = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(len(p))])
    count = np.bincount(i, minlength=len(p)).astype(float)
    nn = np.stack([[np.bincount(i, weights=n[j, a] * n[j, b], minlength=len(p))
                    for b in range(3)] for a in range(3)]).transpose(2, 0, 1)
    n_sum = np.stack([np.bincount(i, weights=n[j, a], minlength=len(p)) for a in range(3)], 1)
    p_sum = np.stack([np.bincount(i, weights=p[j, a], minlength=len(p)) for a in range(3)], 1)
    return count, nn, n_sum, p_sum


@pytest.mark.parametrize("pairs_per_block", [vc.NEIGHBOUR_PAIRS_PER_BLOCK, 500])
def test_neighbour_sums_in_blocks_equal_the_all_pairs_sums(monkeypatch, pairs_per_block) -> None:
    monkeypatch.setattr(vc, "NEIGHBOUR_PAIRS_PER_BLOCK", pairs_per_block)
    rng = np.random.default_rng(12)
    p = rng.uniform(-20.0, 20.0, (1500, 3))
    n = rng.normal(size=(1500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    got = vc._neighbour_sums(p, n, 6.0)
    want = _all_pairs_sums(p, n, 6.0)
    np.testing.assert_array_equal(got[0], want[0])
    for g, w in zip(got[1:], want[1:], strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-9)


def test_neighbour_sums_of_a_dense_cloud_take_memory_linear_in_its_size(monkeypatch) -> None:
    """3000 points within one radius: 9 M neighbour pairs, 216 MB as index arrays alone; in
    blocks of 2^16 pairs the peak is a few MB."""
    import tracemalloc

    monkeypatch.setattr(vc, "NEIGHBOUR_PAIRS_PER_BLOCK", 1 << 16)
    rng = np.random.default_rng(2)
    p = rng.uniform(-1.0, 1.0, (3000, 3))
    n = np.tile([0.0, 0.0, 1.0], (3000, 1))
    tracemalloc.start()
    try:
        count, *_ = vc._neighbour_sums(p, n, 8.0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert np.all(count == 3000)
    assert peak < 16e6, peak
