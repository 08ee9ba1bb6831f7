"""The 48 candidate grasps per box (footnote 1) and the face-frame pose math."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from box_grasping.candidates import (
    CenteredPredictor,
    candidate_grasps,
    canonicalize_face_pose,
    face_frame,
    pose_from_vector,
    pose_to_vector,
    tree_input,
)
from box_grasping.mvbb import Box


@pytest.fixture
def box():
    R = Rotation.from_euler("zyx", [0.4, 0.2, -0.3]).as_matrix()
    return Box(np.array([0.3, -0.2, 0.1]), R, np.array([0.09, 0.06, 0.03]))


class TiltedPredictor:
    def predict(self, X):
        y = np.zeros((len(X), 6))
        y[:, 0], y[:, 1], y[:, 2] = 4.0, 3.0, 10.0
        y[:, 3], y[:, 4] = 0.2, -0.1
        return y


def test_count_and_orthonormal(box):
    c = candidate_grasps(box, TiltedPredictor())
    assert len(c) == 48
    R = c.T_world_hand[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.tile(np.eye(3), (48, 1, 1)),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    np.testing.assert_array_equal(np.bincount(c.face), [8] * 6)
    # all 48 poses distinct for a tilted, off-centre prediction
    flat = np.round(c.T_world_hand.reshape(48, -1), 9)
    assert len(np.unique(flat, axis=0)) == 48


def test_centered_approach_along_minus_face_normal(box):
    c = candidate_grasps(box, CenteredPredictor(depth_mm=20.0))
    normals = {"+x": box.R[:, 0], "-x": -box.R[:, 0], "+y": box.R[:, 1], "-y": -box.R[:, 1],
               "+z": box.R[:, 2], "-z": -box.R[:, 2]}
    faces = ("+x", "-x", "+y", "-y", "+z", "-z")
    for i in range(48):
        f = faces[c.face[i]]
        n = normals[f]
        T = c.T_world_hand[i]
        np.testing.assert_allclose(T[:3, 2], -n, atol=1e-12)
        a = "xyz".index(f[1])
        depth = min(0.02, box.extent[a] / 2.0)
        expected = box.center + n * (box.extent[a] / 2.0 - depth)
        np.testing.assert_allclose(T[:3, 3], expected, atol=1e-12)
        thumb = T[:3, 0]
        in_face = [k for k in range(3) if k != a]
        short = min(in_face, key=lambda k: box.extent[k])
        other = max(in_face, key=lambda k: box.extent[k])
        want = short if c.side[i] == 0 else other
        assert abs(thumb @ box.R[:, want]) == pytest.approx(1.0)


def test_images_are_mirror_and_180_rotation(box):
    c = candidate_grasps(box, TiltedPredictor())
    dims = box.extent
    T_face = box.T_world_box @ face_frame(dims, "+z", "short")
    k = np.flatnonzero((c.face == 4) & (c.side == 0))
    local = [np.linalg.inv(T_face) @ c.T_world_hand[i] for i in k]
    base = pose_from_vector(TiltedPredictor().predict(np.zeros((1, 3))))[0]
    np.testing.assert_allclose(local[0], base, atol=1e-12)
    Rz = np.diag([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(local[1][:3, :3], Rz @ base[:3, :3], atol=1e-12)
    np.testing.assert_allclose(local[1][:3, 3], Rz @ base[:3, 3], atol=1e-12)
    My = np.diag([1.0, -1.0, 1.0])
    np.testing.assert_allclose(local[2][:3, :3], My @ base[:3, :3] @ My, atol=1e-12)
    np.testing.assert_allclose(local[2][:3, 3], My @ base[:3, 3], atol=1e-12)


def test_tree_input_and_pose_vector_roundtrip():
    dims = np.array([0.09, 0.06, 0.03])
    np.testing.assert_allclose(tree_input(dims, "+z", "short"), [60, 90, 30])
    np.testing.assert_allclose(tree_input(dims, "-z", "other"), [90, 60, 30])
    np.testing.assert_allclose(tree_input(dims, "+x", "short"), [30, 60, 90])
    y = np.array([1.0, -2.0, 3.0, 0.1, -0.2, 0.3])
    np.testing.assert_allclose(pose_to_vector(pose_from_vector(y)), y, atol=1e-12)
    T = face_frame(dims, "-y", "other")
    np.testing.assert_allclose(T[:3, 3], [0, -0.03, 0])
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0])
    np.testing.assert_allclose(np.linalg.det(T[:3, :3]), 1.0)
    with pytest.raises(ValueError, match="face"):
        tree_input(dims, "+w", "short")


def test_canonicalization_folds_180_rotation():
    T = pose_from_vector(np.array([3.0, 1.0, 12.0, 0.2, 0.05, -0.1]))
    G = np.eye(4)
    G[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(canonicalize_face_pose(G @ T), T, atol=1e-12)
    np.testing.assert_allclose(canonicalize_face_pose(T), T, atol=1e-12)
    G90 = np.eye(4)
    G90[:3, :3] = Rotation.from_euler("z", np.pi / 2).as_matrix()
    np.testing.assert_allclose(canonicalize_face_pose(G90 @ T, square=True), T, atol=1e-12)
