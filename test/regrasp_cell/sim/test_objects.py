"""Object catalog: names, building, resting, geometry vs collision shapes, surface samples."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pybullet as pb
import pybullet_data
import pytest
from scipy.spatial import Delaunay
from scipy.spatial.transform import Rotation

from regrasp_cell.sim import meshes
from regrasp_cell.sim import objects as cat

NAMED = [n for n in cat.object_names() if not n.startswith("random_")]
RANDOM_SAMPLE = [f"random_{i:03d}" for i in np.random.default_rng(7).choice(1000, 6,
                                                                            replace=False)
                 if i != 168]


@pytest.fixture
def client():
    cid = pb.connect(pb.DIRECT)
    pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
    pb.setGravity(0, 0, -9.81, physicsClientId=cid)
    pb.loadURDF("plane.urdf", physicsClientId=cid)
    yield cid
    pb.disconnect(cid)


def _pose(cid: int, body: int) -> tuple[np.ndarray, np.ndarray]:
    p, q = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
    return np.array(p), np.array(q)


def _angle_deg(q0: np.ndarray, q1: np.ndarray) -> float:
    return float(np.degrees((Rotation.from_quat(q0).inv() * Rotation.from_quat(q1)).magnitude()))


def test_names_and_categories():
    assert cat.object_names("regrasp") == ["cube"]
    assert set(cat.object_names("affordance")) == {"pan", "knife", "basket"}
    assert len(cat.object_names("expert")) == 21
    assert set(cat.object_names("haptic")) == {"bottle", "pipe_joint", "printed_shape"}
    unknown = cat.object_names("unknown")
    assert {"pybullet_mug", "pybullet_duck", "pybullet_teddy"} <= set(unknown)
    assert len(unknown) == 3 + 999 and "random_168" not in unknown
    assert len(set(cat.object_names())) == len(cat.object_names())
    with pytest.raises(ValueError, match="category"):
        cat.object_names("tools")


def test_expert_sizes_and_masses_follow_table_i():
    # (largest, smallest extent mm, mass g) from paper 002 Table I; extents within 12 %
    table = {"bowl": (140, 65, 55), "juice_box": (80, 38, 221), "power_drill": (200, 95, 1190),
             "skillet": (380, 40, 316), "tennis_ball": (71, 71, 46), "screws_box": (125, 55, 444),
             "spray_bottle": (290, 95, 927), "toy_courgette": (145, 49, 15)}
    for name, (big, small, grams) in table.items():
        s = cat.object_spec(name)
        d = np.array(s.dimensions_m) * 1000
        assert s.category == "expert"
        assert abs(d.max() - big) <= 0.12 * big, (name, d)
        assert abs(d.min() - small) <= 0.12 * small, (name, d)
        assert s.nominal_mass_kg == pytest.approx(grams / 1000)
    cube = cat.object_spec("cube")
    assert cube.nominal_mass_kg == pytest.approx(700 * 0.05 ** 3)
    assert cube.dimensions_m == pytest.approx((0.05, 0.05, 0.05), abs=1e-9)


def test_unknown_and_broken_names_raise_value_error(client):
    with pytest.raises(ValueError, match="cube"):
        cat.build_object(client, "no_such_thing", [0, 0, 0.1], [0, 0, 0, 1])
    with pytest.raises(ValueError, match="broken"):
        cat.build_object(client, "random_168", [0, 0, 0.1], [0, 0, 0, 1])
    with pytest.raises(ValueError):
        cat.object_mesh("random_1000")
    with pytest.raises(ValueError, match="position"):
        cat.build_object(client, "cube", [0, np.nan, 0.1], [0, 0, 0, 1])
    with pytest.raises(ValueError, match="scale"):
        cat.build_object(client, "cube", [0, 0, 0.1], [0, 0, 0, 1], scale=-1.0)
    with pytest.raises(ValueError, match="orientation"):
        cat.build_object(client, "cube", [0, 0, 0.1], [0, 0, 0, 0])
    with pytest.raises(ValueError, match="rng"):
        cat.model_points("cube", 10, 42)


@pytest.mark.parametrize("name", [n for n in NAMED if cat.object_spec(n).category != "unknown"])
def test_procedural_object_rests_stably_and_matches_its_aabb(client, name):
    spec = cat.object_spec(name)
    body = cat.build_object(client, name, [0.1, -0.2, spec.rest_height_m + 5e-4], [0, 0, 0, 1])
    p0, q0 = _pose(client, body)
    v, _ = cat.object_mesh(name)
    lo, hi = (np.array(a) for a in pb.getAABB(body, -1, physicsClientId=client))
    # pybullet pads convex-hull AABBs by about 2 mm of collision margin
    assert np.abs(lo - (v.min(0) + p0)).max() < 2.5e-3
    assert np.abs(hi - (v.max(0) + p0)).max() < 2.5e-3
    for _ in range(240):
        pb.stepSimulation(physicsClientId=client)
    p1, q1 = _pose(client, body)
    assert np.linalg.norm(p1 - p0) < 1.5e-3, name
    assert _angle_deg(q0, q1) < 1.0, name
    dyn = pb.getDynamicsInfo(body, -1, physicsClientId=client)
    assert dyn[0] == pytest.approx(spec.nominal_mass_kg)
    assert min(dyn[2]) > 0


@pytest.mark.parametrize("name", ["pybullet_mug", "pybullet_duck", "pybullet_teddy",
                                  *RANDOM_SAMPLE])
def test_unknown_object_builds_settles_and_matches_its_aabb(client, name):
    spec = cat.object_spec(name)
    body = cat.build_object(client, name, [0, 0, spec.rest_height_m + 0.002], [0, 0, 0, 1])
    p0, _ = _pose(client, body)
    v, _ = cat.object_mesh(name)
    lo, hi = (np.array(a) for a in pb.getAABB(body, -1, physicsClientId=client))
    # visual mesh vs collision hulls (+ margin): a few mm
    assert np.abs(lo - (v.min(0) + p0)).max() < 8e-3, name
    assert np.abs(hi - (v.max(0) + p0)).max() < 8e-3, name
    for _ in range(720):
        pb.stepSimulation(physicsClientId=client)
    lin, ang = pb.getBaseVelocity(body, physicsClientId=client)
    assert np.linalg.norm(lin) < 0.01 and np.linalg.norm(ang) < 0.2, name
    assert _pose(client, body)[0][2] > 0.0


@pytest.mark.parametrize("name", ["pan", "basket", "pipe_joint", "mug", "knife"])
def test_vertical_rays_hit_collision_shape_where_they_hit_the_mesh(client, name):
    """Independent reference: open3d ray casting on object_mesh vs pybullet ray tests."""
    spec = cat.object_spec(name)
    pos = np.array([0.0, 0.0, spec.rest_height_m + 0.3])
    q = Rotation.from_euler("xyz", [0.3, -0.2, 0.9]).as_quat()
    body = cat.build_object(client, name, pos, q)
    v, t = cat.object_mesh(name)
    R = Rotation.from_quat(q).as_matrix()
    vw = v @ R.T + pos
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vw.astype(np.float32)),
                        o3d.core.Tensor(t.astype(np.uint32)))
    rng = np.random.default_rng(3)
    lo, hi = vw.min(0), vw.max(0)
    xy = rng.uniform(lo[:2], hi[:2], size=(300, 2))
    start = np.c_[xy, np.full(300, hi[2] + 0.05)]
    end = np.c_[xy, np.full(300, lo[2] - 0.05)]
    rays = np.c_[start, end - start].astype(np.float32)
    t_o3d = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()  # fraction of the segment
    hits = pb.rayTestBatch(start.tolist(), end.tolist(), physicsClientId=client)
    pb_hit = np.array([h[0] == body for h in hits])
    pb_frac = np.array([h[2] for h in hits])
    o3d_hit = np.isfinite(t_o3d)
    depth = (hi[2] - lo[2]) + 0.1
    both = pb_hit & o3d_hit
    assert both.sum() > 50
    assert (pb_hit == o3d_hit).mean() > 0.95
    # pybullet's convex-hull collision margin (about 1 mm along the normal) is the difference
    err = np.abs(pb_frac[both] - t_o3d[both]) * depth
    assert np.median(err) < 1.5e-3 and np.quantile(err, 0.95) < 4e-3, name


@pytest.mark.parametrize("name", ["cube", "pan", "basket", "bottle", "pipe_joint",
                                  "tennis_ball", "pybullet_mug", "random_000"])
def test_model_points_lie_on_the_mesh_with_outward_normals(name):
    pts, nrm = cat.model_points(name, 2000, np.random.default_rng(0))
    assert pts.shape == (2000, 3) and nrm.shape == (2000, 3)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-9)
    v, t = cat.object_mesh(name)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
    d = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    assert d.max() < 2e-5
    again, _ = cat.model_points(name, 2000, np.random.default_rng(0))
    np.testing.assert_array_equal(pts, again)
    if cat.object_spec(name).category != "unknown":
        # outward: a point 1.5 mm along the normal is inside none of the convex parts
        parts = cat._procedural_geometry(name).parts
        probe = pts + 1.5e-3 * nrm
        inside = np.zeros(len(probe), bool)
        for part in parts:
            inside |= Delaunay(part.vertices()).find_simplex(probe) >= 0
        assert inside.mean() < 0.01, name


def test_model_points_are_area_uniform_on_the_cube_and_scale():
    pts, nrm = cat.model_points("cube", 6000, np.random.default_rng(1))
    face = np.argmax(np.abs(nrm), axis=1) * 2 + (nrm[np.arange(6000), np.argmax(np.abs(nrm),
                                                                                  axis=1)] > 0)
    counts = np.bincount(face, minlength=6)
    assert np.all(np.abs(counts - 1000) < 4 * np.sqrt(1000 * 5 / 6))
    assert np.abs(pts).max() == pytest.approx(0.025, abs=1e-9)
    big, _ = cat.model_points("cube", 100, np.random.default_rng(1), scale=2.0)
    assert np.abs(big).max() == pytest.approx(0.05, abs=1e-9)


def test_compound_mass_properties_match_closed_forms():
    m = 2.0
    com, inertia, vol = meshes.compound_mass_properties([meshes.box(0.05, 0.02, 0.01)], m)
    assert vol == pytest.approx(0.1 * 0.04 * 0.02)
    np.testing.assert_allclose(com, 0, atol=1e-12)
    ref = m / 12 * np.diag([0.04 ** 2 + 0.02 ** 2, 0.1 ** 2 + 0.02 ** 2, 0.1 ** 2 + 0.04 ** 2])
    np.testing.assert_allclose(inertia, ref, rtol=1e-9, atol=1e-15)
    r, h = 0.03, 0.1
    com, inertia, vol = meshes.compound_mass_properties([meshes.cylinder(r, h, (0, 0, 0.2))], m)
    assert vol == pytest.approx(np.pi * r * r * h, rel=0.01)
    np.testing.assert_allclose(com, [0, 0, 0.2], atol=1e-12)
    np.testing.assert_allclose(np.diag(inertia), [m * (3 * r * r + h * h) / 12] * 2
                               + [m * r * r / 2], rtol=0.01)
    # two separated boxes: parallel-axis theorem
    parts = [meshes.box(0.01, 0.01, 0.01, (-0.1, 0, 0)), meshes.box(0.01, 0.01, 0.01, (0.1, 0, 0))]
    _, inertia, _ = meshes.compound_mass_properties(parts, m)
    own = m / 12 * (0.02 ** 2 + 0.02 ** 2)
    np.testing.assert_allclose(np.diag(inertia), [own, own + m * 0.01, own + m * 0.01], rtol=1e-9)


def test_build_with_scale_mass_and_friction_overrides(client):
    body = cat.build_object(client, "juice_box", [0, 0, 0.5], [0, 0, 0, 1], scale=1.5)
    dyn = pb.getDynamicsInfo(body, -1, physicsClientId=client)
    assert dyn[0] == pytest.approx(0.221 * 1.5 ** 3)
    lo, hi = pb.getAABB(body, -1, physicsClientId=client)
    np.testing.assert_allclose(np.subtract(hi, lo), np.array([0.06, 0.038, 0.08]) * 1.5,
                               atol=1e-3)
    # box inertia, scaled: m (b^2 + c^2) / 12
    assert dyn[2][0] == pytest.approx(dyn[0] * ((0.038 * 1.5) ** 2 + (0.08 * 1.5) ** 2) / 12,
                                      rel=1e-6)
    body2 = cat.build_object(client, "pybullet_duck", [0.3, 0, 0.5], [0, 0, 0, 1], mass_kg=0.4,
                             lateral_friction=0.3)
    dyn2 = pb.getDynamicsInfo(body2, -1, physicsClientId=client)
    assert dyn2[0] == pytest.approx(0.4) and dyn2[1] == pytest.approx(0.3)


def test_set_object_mass_keeps_shape_inertia(client):
    body = cat.build_object(client, "pan", [0, 0, 0.5], [0, 0, 0, 1])
    before = np.array(pb.getDynamicsInfo(body, -1, physicsClientId=client)[2])
    cat.set_object_mass(client, body, "pan", 0.9)
    dyn = pb.getDynamicsInfo(body, -1, physicsClientId=client)
    assert dyn[0] == pytest.approx(0.9)
    np.testing.assert_allclose(dyn[2], before * 2, rtol=1e-9)
    # and it is the pan's shape inertia: a Monte Carlo estimate over the parts agrees
    parts = cat._procedural_geometry("pan").parts
    rng = np.random.default_rng(5)
    v, _ = cat.object_mesh("pan")
    pts = rng.uniform(v.min(0), v.max(0), size=(200_000, 3))
    inside = np.zeros(len(pts), bool)
    for part in parts:
        inside |= Delaunay(part.vertices()).find_simplex(pts) >= 0
    x = pts[inside] - pts[inside].mean(0)
    mc = 0.9 * np.array([np.mean(x[:, 1] ** 2 + x[:, 2] ** 2), np.mean(x[:, 0] ** 2 + x[:, 2] ** 2),
                         np.mean(x[:, 0] ** 2 + x[:, 1] ** 2)])
    np.testing.assert_allclose(dyn[2], mc, rtol=0.06)
