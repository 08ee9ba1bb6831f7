"""Symmetry groups and canonicalization, checked against brute-force enumeration with scipy."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.perception.symmetry import (
    SymmetryGroup,
    canonicalize_pose,
    canonicalize_rotation,
    rotation_angle_rad,
)


def test_cube_group_is_the_24_axis_permutations():
    G = SymmetryGroup.cube().rotations
    assert len(G) == 24
    # brute force: all signed permutation matrices with determinant +1
    ref = []
    for perm in ([0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]):
        for signs in np.ndindex(2, 2, 2):
            M = np.zeros((3, 3))
            M[np.arange(3), perm] = 1 - 2 * np.array(signs)
            if np.linalg.det(M) > 0:
                ref.append(M)
    assert len(ref) == 24
    for M in ref:
        assert min(np.abs(G - M).max(axis=(1, 2))) < 1e-12


def test_rotated_by_90_deg_estimate_maps_back():
    rng = np.random.default_rng(3)
    G = SymmetryGroup.cube()
    for _ in range(20):
        R_true = Rotation.random(random_state=rng).as_matrix()
        g = Rotation.from_euler("xyz", rng.integers(0, 4, 3) * 90, degrees=True).as_matrix()
        noise = Rotation.from_rotvec(rng.normal(0, 0.02, 3)).as_matrix()
        R_est = R_true @ noise @ g
        R_c, _ = canonicalize_rotation(R_est, R_true, G)
        assert np.abs(R_c - R_true @ noise).max() < 1e-9


def test_canonicalize_matches_brute_force_angle_minimum():
    rng = np.random.default_rng(4)
    G = SymmetryGroup.cube()
    for _ in range(20):
        R = Rotation.random(random_state=rng)
        ref = Rotation.random(random_state=rng)
        angles = [(ref.inv() * R * Rotation.from_matrix(g)).magnitude() for g in G.rotations]
        R_c, k = canonicalize_rotation(R.as_matrix(), ref.as_matrix(), G)
        assert k == int(np.argmin(angles))
        assert rotation_angle_rad(R_c, ref.as_matrix()) == pytest.approx(min(angles), abs=1e-7)
        assert rotation_angle_rad(R.as_matrix(), ref.as_matrix(), G) == pytest.approx(
            min(angles), abs=1e-7)


def test_canonicalize_pose_keeps_translation():
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", 100, degrees=True).as_matrix()
    T[:3, 3] = [0.1, -0.2, 0.3]
    out = canonicalize_pose(T, np.eye(4), SymmetryGroup.cube())
    assert np.allclose(out[:3, 3], T[:3, 3])
    assert rotation_angle_rad(out[:3, :3], np.eye(3)) == pytest.approx(np.deg2rad(10), abs=1e-9)


def test_cyclic_group_and_bad_input():
    C4 = SymmetryGroup.cyclic(4, "z")
    assert len(C4) == 4
    assert rotation_angle_rad(Rotation.from_euler("z", 85, degrees=True).as_matrix(), np.eye(3),
                              C4) == pytest.approx(np.deg2rad(5), abs=1e-9)
    with pytest.raises(ValueError, match="rotations"):
        SymmetryGroup(np.ones((2, 3, 3)))
    with pytest.raises(ValueError, match="T_world_object"):
        canonicalize_pose(np.eye(3), np.eye(4), C4)
