"""Message conversions refuse malformed clouds with a message naming the field."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from regrasp_cell.ros.conversions import cloud_from_points, points_from_cloud


def test_a_cloud_round_trips() -> None:
    points = np.random.default_rng(0).normal(size=(7, 3)).astype(np.float32)
    np.testing.assert_array_equal(points_from_cloud(cloud_from_points(points, "w", Time())), points)


@pytest.mark.parametrize("point_step", [0, 8, 11])
def test_a_point_step_shorter_than_x_y_z_is_refused(point_step: int) -> None:
    cloud = cloud_from_points(np.ones((4, 3), dtype=np.float32), "w", Time())
    cloud.point_step = point_step
    with pytest.raises(ValueError, match=f"point_step must be >= 12.*got {point_step}"):
        points_from_cloud(cloud)
