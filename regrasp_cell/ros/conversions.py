"""Conversions between numpy arrays and ROS messages (points, poses, clouds, stamps)."""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

_XYZ_FIELDS = [
    PointField(name=name, offset=4 * i, datatype=PointField.FLOAT32, count=1)
    for i, name in enumerate("xyz")
]


def stamp_from_ns(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def ns_from_stamp(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def cloud_from_points(points: np.ndarray, frame_id: str, stamp: Time) -> PointCloud2:
    """PointCloud2 with float32 x, y, z from an (N, 3) or organized (H, W, 3) array in m."""
    array = np.ascontiguousarray(points, dtype=np.float32)
    if array.ndim == 2 and array.shape[1] == 3:
        height, width = 1, array.shape[0]
    elif array.ndim == 3 and array.shape[2] == 3:
        height, width = array.shape[:2]
    else:
        raise ValueError(f"points must have shape (N, 3) or (H, W, 3), got {array.shape}")
    return PointCloud2(
        header=Header(stamp=stamp, frame_id=frame_id),
        height=height,
        width=width,
        fields=_XYZ_FIELDS,
        is_bigendian=False,
        point_step=12,
        row_step=12 * width,
        data=array.tobytes(),
        is_dense=bool(np.isfinite(array).all()),
    )


FLOAT32_BYTES = 4


def points_from_cloud(cloud: PointCloud2) -> np.ndarray:
    """(H*W, 3) float32 x, y, z of a PointCloud2 whose fields include float32 x, y, z."""
    offsets = {f.name: f.offset for f in cloud.fields if f.datatype == PointField.FLOAT32}
    if not {"x", "y", "z"} <= offsets.keys():
        raise ValueError("cloud must have float32 fields x, y, z")
    needed = max(offsets[a] for a in "xyz") + FLOAT32_BYTES
    if cloud.point_step < needed:
        raise ValueError(f"cloud.point_step must be >= {needed} (the bytes up to the end of its "
                         f"x, y, z fields), got {cloud.point_step}")
    count = cloud.height * cloud.width
    raw = np.frombuffer(bytes(cloud.data), dtype=np.uint8)
    if raw.size < count * cloud.point_step:
        raise ValueError(f"cloud data holds {raw.size} bytes, expected {count * cloud.point_step}")
    rows = raw[: count * cloud.point_step].reshape(count, cloud.point_step)
    dtype = np.dtype(">f4" if cloud.is_bigendian else "<f4")
    return np.stack(
        [rows[:, offsets[a] : offsets[a] + FLOAT32_BYTES].copy().view(dtype)[:, 0]
         for a in "xyz"], axis=1,
    ).astype(np.float32)


def point_from_vector(v: object) -> Point:
    """geometry_msgs/Point of a 3-vector (m)."""
    x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
    return Point(x=x, y=y, z=z)


def crop_bounds(roi_min: Point, roi_max: Point) -> tuple[np.ndarray, np.ndarray] | None:
    """A request's crop box (lo, hi), or None when both corners are zero (no crop);
    ValueError naming the fields when it is not finite with roi_max > roi_min."""
    lo = np.array([roi_min.x, roi_min.y, roi_min.z])
    hi = np.array([roi_max.x, roi_max.y, roi_max.z])
    if not (np.any(lo != 0) or np.any(hi != 0)):
        return None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise ValueError("roi_min/roi_max: expected finite bounds with roi_max > roi_min")
    return lo, hi


def pose_from_matrix(T: np.ndarray) -> Pose:
    """geometry_msgs/Pose of a 4x4 homogeneous transform (quaternion x, y, z, w)."""
    from scipy.spatial.transform import Rotation

    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T[:3, 3])
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    pose.orientation.x, pose.orientation.y = float(x), float(y)
    pose.orientation.z, pose.orientation.w = float(z), float(w)
    return pose


def matrix_from_pose(pose: Pose) -> np.ndarray:
    """4x4 homogeneous transform of a geometry_msgs/Pose; ValueError on a non-finite or zero one.

    A non-unit orientation quaternion is normalised (q / |q|), not refused: messages carry
    float64 quaternions that round trips leave a little off unit length."""
    from scipy.spatial.transform import Rotation

    q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w])
    p = np.array([pose.position.x, pose.position.y, pose.position.z])
    if not (np.isfinite(q).all() and np.isfinite(p).all()):
        raise ValueError(f"pose must be finite, got position {p.tolist()} orientation {q.tolist()}")
    norm = np.linalg.norm(q)
    if norm < 1e-9:
        raise ValueError("pose orientation must be a non-zero quaternion")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q / norm).as_matrix()
    T[:3, 3] = p
    return T


def pose_stamped(T: np.ndarray, frame_id: str, stamp: Time) -> PoseStamped:
    return PoseStamped(header=Header(stamp=stamp, frame_id=frame_id), pose=pose_from_matrix(T))
