"""Hand boxes sit where a Panda's fingers and palm are, for any hand pose and gap."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.perception.hand import PANDA_FINGER_EXTENT_M, hand_boxes


def test_boxes_follow_the_hand_pose_and_gap() -> None:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [180, 0, 30], degrees=True).as_matrix()
    T[:3, 3] = [0.4, -0.1, 0.3]
    gap = 0.05
    left, right, palm = hand_boxes(T, gap)
    inner = gap / 2 + PANDA_FINGER_EXTENT_M[1] / 2
    y_axis = T[:3, 1]
    np.testing.assert_allclose(left.center, T[:3, 3] - inner * y_axis + -0.015 * T[:3, 2])
    np.testing.assert_allclose(right.center, T[:3, 3] + inner * y_axis + -0.015 * T[:3, 2])
    # a point between the fingers (where a held cube is) is in no box; points on the pads are
    between = T[:3, 3] + 0.02 * y_axis
    on_pad = T[:3, 3] + (gap / 2 + 0.005) * y_axis
    assert not any(b.contains(between[None])[0] for b in (left, right, palm))
    assert right.contains(on_pad[None])[0]
    assert palm.contains((T[:3, 3] - 0.075 * T[:3, 2])[None])[0]


@pytest.mark.parametrize(("gap", "field"), [(-0.01, "finger_gap_m"), (np.nan, "finger_gap_m")])
def test_bad_input_names_the_field(gap: float, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        hand_boxes(np.eye(4), gap)
    with pytest.raises(ValueError, match="T_world_hand"):
        hand_boxes(np.eye(3), 0.05)
