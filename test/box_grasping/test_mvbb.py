"""MVBB fitting and decomposition on shapes with known answers (paper 002, Sec. II)."""

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from box_grasping.errors import CloudError
from box_grasping.mvbb import MIN_EXTENT_M, SplitRule, best_cut, decompose, fit_box


def box_surface(n, ext, rng, center=(0.0, 0.0, 0.0)):
    """n points uniform on the surface of an axis-aligned box of full extents `ext`."""
    ext = np.asarray(ext, dtype=float)
    areas = np.repeat([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]], 2)
    face = rng.choice(6, n, p=areas / areas.sum())
    p = rng.uniform(-0.5, 0.5, (n, 3)) * ext
    axis = face // 2
    p[np.arange(n), axis] = np.where(face % 2 == 0, -0.5, 0.5) * ext[axis]
    return p + np.asarray(center)


def l_shape(n, rng):
    bar = box_surface(int(0.6 * n), [0.12, 0.04, 0.04], rng)
    post = box_surface(n - int(0.6 * n), [0.04, 0.04, 0.08], rng, center=(0.04, 0.0, 0.06))
    return np.vstack([bar, post])


def mug(n, rng, R=0.04, H=0.1, Rt=0.035, rt=0.008, cx=0.045):
    """Cylinder side + bottom disk, and a torus handle in the x-z plane outside the body."""
    nb = int(0.8 * n)
    th, z = rng.uniform(0, 2 * np.pi, nb), rng.uniform(0, H, nb)
    body = np.c_[R * np.cos(th), R * np.sin(th), z]
    nd = nb // 6
    r, a = R * np.sqrt(rng.random(nd)), rng.uniform(0, 2 * np.pi, nd)
    body[:nd] = np.c_[r * np.cos(a), r * np.sin(a), np.zeros(nd)]
    handle = np.zeros((0, 3))
    while len(handle) < n - nb:
        u, v = rng.uniform(0, 2 * np.pi, (2, 4 * n))
        keep = rng.random(4 * n) < (Rt + rt * np.cos(v)) / (Rt + rt)
        u, v = u[keep], v[keep]
        p = np.c_[cx + (Rt + rt * np.cos(v)) * np.cos(u), rt * np.sin(v),
                  H / 2 + (Rt + rt * np.cos(v)) * np.sin(u)]
        handle = np.vstack([handle, p[p[:, 0] > R]])
    return np.vstack([body, handle[: n - nb]])


def test_cube_stays_one_box_any_orientation():
    rng = np.random.default_rng(0)
    R = Rotation.from_euler("xyz", [0.3, -0.7, 1.1]).as_matrix()
    pts = box_surface(4000, [0.06, 0.06, 0.06], rng) @ R.T + [0.3, -0.1, 0.05]
    boxes = decompose(pts)
    assert len(boxes) == 1
    np.testing.assert_allclose(boxes[0].extent, 0.06, atol=1.5e-3)
    assert boxes[0].contains(pts).all()


def test_l_shape_becomes_two_boxes():
    rng = np.random.default_rng(1)
    pts = l_shape(5000, rng)
    boxes = decompose(pts)
    assert len(boxes) == 2
    ext = sorted((tuple(np.round(b.extent * 1000)) for b in boxes), reverse=True)
    np.testing.assert_allclose(ext[0], [120, 40, 40], atol=2.5)
    np.testing.assert_allclose(ext[1], [80, 40, 40], atol=2.5)
    assert sum(b.n_points for b in boxes) == len(pts)


def test_mug_becomes_body_and_handle():
    rng = np.random.default_rng(2)
    pts = mug(5000, rng)
    boxes = decompose(pts)
    assert len(boxes) == 2
    body, handle = sorted(boxes, key=lambda b: -b.volume)
    np.testing.assert_allclose(np.sort(body.extent), [0.08, 0.08, 0.10], atol=2.5e-3)
    assert handle.center[0] > 0.055  # outside the body (radius 40 mm)
    outside = pts[:, 0] > 0.045
    assert handle.contains(pts[outside]).mean() > 0.95
    assert handle.volume < 0.2 * body.volume


def test_fit_box_is_near_open3d_minimal_on_raw_points():
    rng = np.random.default_rng(3)
    for _ in range(4):
        R = Rotation.random(random_state=rng).as_matrix()
        ext = rng.uniform(0.02, 0.12, 3)
        pts = (rng.uniform(-0.5, 0.5, (1500, 3)) * ext) @ R.T
        ref = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        ref_vol = ref.get_minimal_oriented_bounding_box(robust=False).volume()
        box = fit_box(pts)
        assert box.contains(pts).all()
        assert box.volume <= 1.05 * ref_vol
        assert box.volume >= 0.999 * ref_vol  # Open3D's is the minimum it finds: sanity
        np.testing.assert_allclose(box.R.T @ box.R, np.eye(3), atol=1e-9)
        assert np.linalg.det(box.R) == pytest.approx(1.0)
        assert np.all(np.diff(box.extent) <= 0)


def test_planar_subset_uses_min_area_rectangle():
    rng = np.random.default_rng(4)
    square = rng.uniform(-0.025, 0.025, (400, 2))
    c, s = np.cos(0.5), np.sin(0.5)
    pts = np.c_[square @ np.array([[c, s], [-s, c]]), np.zeros(400)]
    for method in ("hull", "open3d"):
        box = fit_box(pts, method=method)
        assert box.method == "planar_hull"
        np.testing.assert_allclose(box.extent[:2], 0.05, atol=1e-3)  # AABB would be ~69 mm
        assert box.extent[2] == MIN_EXTENT_M
        assert box.contains(pts).all()


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_tiny_and_collinear_subsets_do_not_crash(n):
    rng = np.random.default_rng(5)
    line = np.outer(rng.uniform(0, 0.05, n), [1.0, 2.0, 0.5])
    for pts in (line, rng.uniform(-0.01, 0.01, (n, 3)), np.repeat(line[:1], n, axis=0)):
        box = fit_box(pts)
        assert np.all(box.extent >= MIN_EXTENT_M)
        assert box.contains(pts, margin=1e-9).all()
        assert np.isfinite(box.volume) and box.volume > 0


def test_flat_l_decomposes_without_crash():
    rng = np.random.default_rng(6)
    a = np.c_[rng.uniform(0, 0.12, 2000), rng.uniform(0, 0.03, 2000), np.zeros(2000)]
    b = np.c_[rng.uniform(0, 0.03, 1000), rng.uniform(0.03, 0.1, 1000), np.zeros(1000)]
    boxes = decompose(np.vstack([a, b]), rule=SplitRule(t=1e-7))
    assert len(boxes) == 2


def test_best_cut_matches_brute_force():
    rng = np.random.default_rng(7)
    local = rng.uniform(-1, 1, (60, 3)) * [0.05, 0.02, 0.01]
    local[:20, 0] += 0.2
    cut = best_cut(local, min_points=3)
    best = np.inf
    for k in range(3):
        for m in range(3):
            if m == k:
                continue
            face = np.ptp(local[:, k]) * np.ptp(local[:, m])
            for v in np.unique(local[:, k])[:-1]:
                L, Rr = local[local[:, k] <= v], local[local[:, k] > v]
                if len(L) < 3 or len(Rr) < 3:
                    continue
                area = np.ptp(L[:, k]) * np.ptp(L[:, m]) + np.ptp(Rr[:, k]) * np.ptp(Rr[:, m])
                best = min(best, area / face)
    assert cut.ratio == pytest.approx(best, rel=1e-12)
    assert cut.axis == 0 and cut.n_left in (40, 20)


def test_split_rule_meanings():
    rng = np.random.default_rng(8)
    pts = l_shape(3000, rng)
    assert len(decompose(pts, rule=SplitRule(t=1.0))) == 1  # no child of 1 m^3
    # bar 192 cm^3, post 128 cm^3; the bounding box is 120x40x120 mm = 576 cm^3
    assert len(decompose(pts, rule=SplitRule(t=2e-4, t_meaning="abs_gain_m3"))) == 2
    assert len(decompose(pts, rule=SplitRule(t=3e-4, t_meaning="abs_gain_m3"))) == 1
    assert len(decompose(pts, rule=SplitRule(t=0.4, t_meaning="rel_gain"))) == 2
    assert len(decompose(pts, rule=SplitRule(t=0.6, t_meaning="rel_gain"))) == 1
    assert len(decompose(pts, rule=SplitRule(min_points=2000))) == 1
    with pytest.raises(ValueError, match="t must be"):
        decompose(pts, rule=SplitRule(t=-1.0))
    with pytest.raises(ValueError, match="t_meaning"):
        decompose(pts, rule=SplitRule(t_meaning="litres"))


def test_bad_clouds_raise_value_errors():
    with pytest.raises(ValueError, match="empty"):
        decompose(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="shape"):
        fit_box(np.zeros((10, 2)))
    bad = np.zeros((10, 3))
    bad[3, 1] = np.nan
    with pytest.raises(CloudError, match="non-finite"):
        decompose(bad)
