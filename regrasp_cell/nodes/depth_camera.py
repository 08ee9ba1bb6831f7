"""depth_camera: the simulated depth cameras as a ROS driver (a plugin of sim_world).

Runs in sim_world's process. Images are rendered only when `~/capture` is called (never on
ordinary physics steps), all requested views from one snapshot of the scene, with the
trial's Kinect-like noise (depth-dependent Gaussian, dropout, quantization).

Serves: `~/capture` (regrasp_cell_interfaces/srv/CaptureClouds): organized PointCloud2 per
view (frame `world`, float32 x y z in m, NaN where there is no return) and the fused cloud
(valid points of all delivered views); cameras whose frame was lost (fault injection) are
listed in `dropped`. With a crop box (`roi_min`, `roi_max`) only the pixels that can see the
box are rendered.
Publishes: each delivered view on `<topic_prefix>/<camera>/points` and the fused cloud on
`<topic_prefix>/fused/points` (sensor_msgs/msg/PointCloud2, SNAPSHOT_QOS), so the bag recorder
records what the caller saw.
Subscribes: nothing (besides /clock through use_sim_time).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from regrasp_cell_interfaces.srv import CaptureClouds
from sensor_msgs.msg import PointCloud2

from regrasp_cell.nodes.sim_hardware import require_node_world
from regrasp_cell.ros.conversions import cloud_from_points, crop_bounds, stamp_from_ns
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import SNAPSHOT_QOS
from regrasp_cell.ros.services import guarded


@dataclass(frozen=True)
class DepthCameraConfig:
    world_name: str = param("cell", "name of the simulated world registered by sim_world")
    cameras: list[str] = param(
        [], "cameras of the scene this driver serves (names from the scene config); empty = all"
    )
    topic_prefix: str = param("/cameras", "clouds go to <prefix>/<camera>/points")
    fused_name: str = param("fused", "the fused cloud goes to <prefix>/<fused_name>/points")
    frame_id: str = param("world", "frame_id of the clouds (the points are in the world frame)")

    def __post_init__(self) -> None:
        if not self.topic_prefix.startswith("/"):
            raise ValueError(
                f"parameter 'topic_prefix' must be an absolute topic, got {self.topic_prefix!r}"
            )
        if self.fused_name in self.cameras:
            raise ValueError(f"parameter 'fused_name' {self.fused_name!r} is also a camera name")


class DepthCamera(CellNode):
    """Renders the world's depth cameras on request and publishes what it rendered."""

    config_type = DepthCameraConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("depth_camera", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        cfg = self.config
        self.hardware = require_node_world(self, cfg.world_name)
        rig = self.hardware.cell.cameras
        available = rig.names if rig is not None else []
        if not available:
            raise ValueError(f"parameter 'world_name': world {cfg.world_name!r} has no cameras")
        unknown = [c for c in cfg.cameras if c not in available]
        if unknown:
            raise ValueError(f"parameter 'cameras': unknown cameras {unknown!r}; the scene has "
                             f"{available!r}")
        self.camera_names = list(cfg.cameras) or list(available)
        if cfg.fused_name in self.camera_names:
            raise ValueError(f"parameter 'fused_name' {cfg.fused_name!r} is also a camera name")
        prefix = cfg.topic_prefix.rstrip("/")
        self._pubs = {
            name: self.create_publisher(PointCloud2, f"{prefix}/{name}/points", SNAPSHOT_QOS)
            for name in self.camera_names
        }
        self._fused_pub = self.create_publisher(
            PointCloud2, f"{prefix}/{cfg.fused_name}/points", SNAPSHOT_QOS
        )
        self.create_service(CaptureClouds, "~/capture", guarded(self, self._on_capture))

    def _on_capture(
        self, request: CaptureClouds.Request, response: CaptureClouds.Response
    ) -> Any:
        names = list(request.cameras) or self.camera_names
        unknown = [n for n in names if n not in self.camera_names]
        if unknown:
            raise ValueError(f"cameras: unknown {unknown!r}; this driver serves "
                             f"{self.camera_names!r}")
        if len(set(names)) != len(names):
            raise ValueError(f"cameras: each camera at most once, got {names!r}")
        roi = crop_bounds(request.roi_min, request.roi_max)
        frames = self.hardware.cell.cameras.capture_all(names, roi=roi)
        stamp = stamp_from_ns(self.hardware.time_ns())
        frame_id = self.config.frame_id
        for name in names:
            frame = frames[name]
            if frame is None:
                response.dropped.append(name)
                continue
            if request.fused_only and self._pubs[name].get_subscription_count() == 0:
                continue  # nobody would see this view's cloud
            cloud = cloud_from_points(frame.points_world, frame_id, stamp)
            self._pubs[name].publish(cloud)
            if not request.fused_only:
                response.cameras.append(name)
                response.clouds.append(cloud)
        fused = cloud_from_points(self.hardware.cell.cameras.fused_cloud(frames), frame_id, stamp)
        self._fused_pub.publish(fused)
        response.fused = fused
        delivered = len(names) - len(response.dropped)
        response.success = delivered > 0
        response.message = (
            f"{delivered} of {len(names)} views, {fused.width} fused points"
            + (f"; dropped {list(response.dropped)}" if response.dropped else "")
        )
        return response


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: DepthCamera(), args)
