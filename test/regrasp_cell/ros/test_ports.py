"""Message <-> record conversions and the event sink of the campaign ports' ROS side (no
nodes needed)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from regrasp_cell_interfaces.msg import TactileState
from scipy.spatial.transform import Rotation
from std_msgs.msg import Header

from regrasp_cell.campaign import StepFailed
from regrasp_cell.campaign.effects import Resend
from regrasp_cell.ros.conversions import stamp_from_ns
from regrasp_cell.ros.ports import (
    RosTrialEvents,
    pose_from_quat_pose,
    quat_pose,
    tactile_reading,
    tactile_state,
)
from regrasp_cell.testing.fake_ports import FakeCampaignLog


def _state(rng: np.random.Generator) -> TactileState:
    q = [float(v) for v in Rotation.from_euler("xyz", rng.normal(size=3)).as_quat()]
    return TactileState(
        header=Header(stamp=stamp_from_ns(1_234_567_890_123), frame_id="world"),
        fingers=["thumb", "index", "middle", "ring"],
        forces=[Vector3(x=float(a), y=float(b), z=float(c)) for a, b, c in rng.normal(size=(4, 3))],
        in_contact=[True, False, True, True], contact_finger=[0, 2, 2, 3],
        contact_points=[Point(x=float(a), y=float(b), z=float(c))
                        for a, b, c in rng.normal(size=(4, 3))],
        contact_normals=[Vector3(x=1.0, y=0.0, z=0.0)] * 4,
        hand_pose=Pose(position=Point(x=0.1, y=0.2, z=0.3),
                       orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])),
        state="grasping")


def test_a_tactile_state_survives_the_reading_bit_for_bit() -> None:
    msg = _state(np.random.default_rng(3))
    reading = tactile_reading(msg)
    assert reading.forces_n.shape == (4, 3) and reading.in_contact.dtype == bool
    assert reading.stamp_ns == 1_234_567_890_123
    back = tactile_state(reading)
    assert back == msg and repr(back) == repr(msg)


def test_a_pose_keeps_its_quaternion_exactly() -> None:
    """A 4x4 matrix rounds the quaternion (about half of random yaws differ in the last bit);
    the exact-pose record does not."""
    rng = np.random.default_rng(0)
    for yaw in rng.uniform(-np.pi, np.pi, 50):
        q = [float(v) for v in Rotation.from_euler("z", yaw).as_quat()]
        pose = Pose(orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
        assert pose_from_quat_pose(quat_pose(pose)) == pose


def test_the_trial_logic_events_go_into_the_campaign_log_once_it_runs() -> None:
    node = SimpleNamespace(campaign=None)
    events = RosTrialEvents(node)  # built with the ports, before start_campaign
    resend = Resend("gripper_driver", "close", 2, 2, True, "gap 31.0 mm", "gap 80.0 mm")
    with pytest.raises(StepFailed, match="before the campaign started"):
        events.event(resend.event(3, 103))
    node.campaign = SimpleNamespace(log=FakeCampaignLog())
    events.event(resend.event(3, 103))
    assert node.campaign.log.resends() == [(3, resend)]
