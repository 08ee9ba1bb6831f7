"""Section III protocol: 56 boxes, 216 distinct grasps, 648 demonstrations; the record."""

import itertools

import numpy as np
import pytest

from box_grasping.demonstrations import (
    EDGE_VALUES_MM,
    Demonstration,
    load_demonstrations,
    protocol,
    protocol_boxes,
    protocol_grasps,
    save_demonstrations,
    synthetic_demonstrations,
)


def test_56_boxes_are_the_distinct_cuboids():
    boxes = protocol_boxes()
    brute = {tuple(sorted(p, reverse=True)) for p in itertools.product(EDGE_VALUES_MM, repeat=3)}
    assert len(boxes) == 56 and set(boxes) == brute
    assert (15, 15, 15) in boxes and (90, 90, 90) in boxes


def test_grasp_counts_match_face_symmetry_by_brute_force():
    total = 0
    for box in protocol_boxes():
        # independent count: the 6 faces as (sorted in-face sides, depth), deduplicated
        faces = set()
        for a in range(3):
            sides = tuple(sorted(box[i] for i in range(3) if i != a))
            faces.add((sides, box[a]))
        expected = sum(1 if s[0] == s[1] else 2 for s, _ in faces)
        grasps = protocol_grasps(box)
        assert len(grasps) == expected
        assert len({(g.face, g.side) for g in grasps}) == expected
        total += expected
    assert total == 216
    assert len(protocol()) == 648
    assert len(protocol(repetitions=1)) == 216
    examples = [(90, 60, 30), (60, 60, 30), (45, 45, 45)]
    assert [len(protocol_grasps(b)) for b in examples] == [6, 3, 1]


def test_synthetic_demonstrations_and_json_roundtrip(tmp_path):
    demos = synthetic_demonstrations(np.random.default_rng(0))
    assert len(demos) == 648 and all(d.source == "synthetic_model" for d in demos)
    for d in demos[:50]:
        R = d.T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        # the TCP lies inside the box (depth >= 0 below the face)
        assert np.all(np.abs(d.T[:3, 3]) <= np.asarray(d.box_dims_m) / 2 + 0.01)
    path = tmp_path / "demos.json"
    save_demonstrations(path, demos[:10])
    back = load_demonstrations(path)
    assert back == demos[:10]


def test_record_validation():
    ok = dict(box_dims_m=(0.09, 0.06, 0.03), face="+z", side="short", T_box_hand=np.eye(4),
              success=True, source="human_mocap")
    Demonstration(**ok)
    with pytest.raises(ValueError, match="box_dims_m"):
        Demonstration(**{**ok, "box_dims_m": (0.09, -0.06, 0.03)})
    with pytest.raises(ValueError, match="source"):
        Demonstration(**{**ok, "source": "youtube"})
    with pytest.raises(ValueError, match="rotation"):
        Demonstration(**{**ok, "T_box_hand": np.diag([1.0, 1.0, -1.0, 1.0])})
    with pytest.raises(ValueError, match="face"):
        Demonstration(**{**ok, "face": "top"})
    with pytest.raises(ValueError, match="repetitions"):
        protocol(repetitions=0)


def test_from_world_poses_expresses_hand_in_box_frame():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    T_wb, T_bh = np.eye(4), np.eye(4)
    T_wb[:3, :3], T_wb[:3, 3] = Rotation.random(random_state=rng).as_matrix(), [1, 2, 0.5]
    T_bh[:3, :3], T_bh[:3, 3] = Rotation.random(random_state=rng).as_matrix(), [0, 0, 0.02]
    d = Demonstration.from_world_poses(T_wb, T_wb @ T_bh, (0.06, 0.045, 0.03), "+z", "other",
                                       success=False, source="human_mocap")
    np.testing.assert_allclose(d.T, T_bh, atol=1e-12)
    assert d.success is False
