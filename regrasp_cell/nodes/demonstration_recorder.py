"""demonstration_recorder: records skilled-operator demonstrations on boxes (paper 002, Sec. III).

A motion-capture system publishes the pose of the handheld hand (`hand_topic`,
geometry_msgs/PoseStamped, the hand's TCP frame) and of the box (`box_topic`, PoseStamped; or
the fixed `box_pose` parameter when the box is fixed to the platform and `box_topic` is empty),
both in one world frame.  The operator (or the acquisition script) marks each demonstration
through `~/mark` (regrasp_cell_interfaces/srv/ExpertDemoMark): START with the box dimensions,
face, side and repetition opens the demonstration's bag; GRASP marks the instant the hand holds
the box (the pose that becomes the demonstration); STOP with the outcome closes the bag; ABORT
discards it.

Bags: one rosbag2/MCAP bag per demonstration in `<bag_root>/<campaign>/trial_NNNNNN`, through
regrasp_cell.bagio.CampaignRecorder (crash-safe index, resumes numbering after a restart),
with topics `/demo/hand_pose`, `/demo/box_pose` (PoseStamped) and `/demo/events`
(ExpertDemoEvent).  `expert_demos_from_bags` (box_grasping.demo_bags) turns a campaign
into the demonstrations file the expert tree trains on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import serialize_message
from regrasp_cell_interfaces.msg import ExpertDemoEvent
from regrasp_cell_interfaces.srv import ExpertDemoMark

from box_grasping.candidates import FACES, SIDES
from regrasp_cell.bagio import CampaignRecorder, TopicSpec
from regrasp_cell.ros.conversions import stamp_from_ns
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import COMMAND_QOS
from regrasp_cell.ros.services import guarded

HAND = TopicSpec("/demo/hand_pose", "geometry_msgs/msg/PoseStamped")
BOX = TopicSpec("/demo/box_pose", "geometry_msgs/msg/PoseStamped")
EVENTS = TopicSpec("/demo/events", "regrasp_cell_interfaces/msg/ExpertDemoEvent")
_M = ExpertDemoMark.Request


@dataclass(frozen=True)
class DemonstrationRecorderConfig:
    bag_root: str = param("bags", "folder of the campaign folders")
    campaign: str = param("expert_demos", "campaign: folder of this session's demonstrations")
    hand_topic: str = param("/mocap/hand", "tracked hand TCP pose (PoseStamped)")
    box_topic: str = param("/mocap/box", "tracked box pose (PoseStamped); empty = box_pose")
    box_pose: list[float] = param(
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        "fixed box pose x y z qx qy qz qw (m) when box_topic is empty",
    )
    frame_id: str = param("world", "frame of the fixed box pose")

    def __post_init__(self) -> None:
        v = np.asarray(self.box_pose, float)
        if v.shape != (7,) or not np.isfinite(v).all() or np.linalg.norm(v[3:]) < 1e-9:
            raise ValueError("parameter 'box_pose' must be 7 finite numbers with a non-zero "
                             f"quaternion, got {self.box_pose!r}")
        if not self.hand_topic:
            raise ValueError("parameter 'hand_topic' must be non-empty")


class DemonstrationRecorder(CellNode):
    """Writes one bag per marked demonstration."""

    config_type = DemonstrationRecorderConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("demonstration_recorder", **node_kwargs)
        self.config = cfg = declare_config(self, self.config_type)
        self.recorder = CampaignRecorder(cfg.bag_root, cfg.campaign)
        for note in self.recorder.notes:
            self.get_logger().warning(note)
        self.open_demo: ExpertDemoEvent | None = None
        self.hand_poses_n = 0  # recorded in the open demonstration
        self.box_poses_n = 0
        self.create_subscription(PoseStamped, cfg.hand_topic, self._on_hand, COMMAND_QOS)
        if cfg.box_topic:
            self.create_subscription(PoseStamped, cfg.box_topic, self._on_box, COMMAND_QOS)
        self.create_service(ExpertDemoMark, "~/mark", guarded(self, self._on_mark))

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _write(self, spec: TopicSpec, msg: Any) -> None:
        if self.open_demo is not None:
            self.recorder.write(int(self.open_demo.demo_id), spec, self._now_ns(),
                                serialize_message(msg))

    def _on_hand(self, msg: PoseStamped) -> None:
        if self.open_demo is not None:
            self.hand_poses_n += 1
            self._write(HAND, msg)

    def _on_box(self, msg: PoseStamped) -> None:
        if self.open_demo is not None:
            self.box_poses_n += 1
            self._write(BOX, msg)

    def _fixed_box(self) -> PoseStamped:
        msg = PoseStamped()
        msg.header.frame_id = self.config.frame_id
        msg.header.stamp = stamp_from_ns(self._now_ns())
        p, o = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z, o.x, o.y, o.z, o.w = (float(v) for v in self.config.box_pose)
        return msg

    def _on_mark(self, request: ExpertDemoMark.Request,
                 response: ExpertDemoMark.Response) -> ExpertDemoMark.Response:
        kind = int(request.kind)
        demo_id = int(self.open_demo.demo_id) if self.open_demo is not None else -1
        if kind == _M.START:
            demo_id = self._start(request)
        elif kind in (_M.GRASP, _M.STOP, _M.ABORT):
            if self.open_demo is None:
                raise ValueError("kind: no demonstration is open (send START first)")
            if kind == _M.GRASP and not self.hand_poses_n:
                raise ValueError(f"kind: GRASP before any hand pose on {self.config.hand_topic}")
            event = self._event(kind, request)
            self._write(EVENTS, event)
            if kind == _M.STOP:
                self.recorder.end_trial(int(event.demo_id),
                                        "success" if request.success else "failure",
                                        self._now_ns())
                self.open_demo = None
            elif kind == _M.ABORT:
                self.recorder.abort_trial(int(event.demo_id))
                self.open_demo = None
        else:
            raise ValueError(f"kind must be START, GRASP, STOP or ABORT (0..3), got {kind}")
        response.success = True
        response.demo_id = demo_id
        response.message = f"{('START', 'GRASP', 'STOP', 'ABORT')[kind]} of demonstration " \
                           f"{demo_id}"
        return response

    def _start(self, request: ExpertDemoMark.Request) -> int:
        if self.open_demo is not None:
            raise ValueError(f"kind: demonstration {self.open_demo.demo_id} is still open "
                             "(STOP or ABORT it first)")
        dims = [float(v) for v in request.box_dims_m]
        if len(dims) != 3 or not all(math.isfinite(v) and v > 0 for v in dims):
            raise ValueError(f"box_dims_m must be 3 lengths > 0 (m), got {dims}")
        if request.face not in FACES:
            raise ValueError(f"face must be one of {FACES}, got {request.face!r}")
        if request.side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {request.side!r}")
        demo_id = self.recorder.next_trial_id
        self.recorder.begin_trial(demo_id, self._now_ns())
        self.open_demo = ExpertDemoEvent(
            demo_id=demo_id, box_dims_m=dims, face=request.face, side=request.side,
            repetition=int(request.repetition))
        self.hand_poses_n = self.box_poses_n = 0
        self._write(EVENTS, self._event(_M.START, request))
        if not self.config.box_topic:
            self._write(BOX, self._fixed_box())
        return demo_id

    def _event(self, kind: int, request: ExpertDemoMark.Request) -> ExpertDemoEvent:
        base = self.open_demo
        return ExpertDemoEvent(
            stamp=stamp_from_ns(self._now_ns()), kind=kind, demo_id=base.demo_id,
            box_dims_m=list(base.box_dims_m), face=base.face, side=base.side,
            repetition=base.repetition, success=bool(request.success), note=request.note)

    def destroy_node(self) -> None:
        self.recorder.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: DemonstrationRecorder(), args)
