"""Hand-made grasp-and-drop campaigns (GraspDropTrial records in trial bags) for tests."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from grasp_density.data import TRIALS_TOPIC
from grasp_density.grasp_drop import error_class
from regrasp_cell.bagio import CampaignRecorder, TopicSpec
from regrasp_cell.bagio.typestore import cell_typestore

SPEC = TopicSpec(TRIALS_TOPIC, "regrasp_cell_interfaces/msg/GraspDropTrial")


def _pose(store, T: np.ndarray):
    Pose, Point, Quaternion = (store.types[f"geometry_msgs/msg/{n}"]
                               for n in ("Pose", "Point", "Quaternion"))
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return Pose(position=Point(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                orientation=Quaternion(x=x, y=y, z=z, w=w))


def write_grasp_drop_campaign(
    root: Path, campaign: str, plan: Sequence[tuple[str, str, str, int]], seed: int = 4
) -> dict[int, np.ndarray]:
    """A campaign of `plan` rows (object, mode, outcome, count), every object estimated at
    (0.5, 0, 0.01) m (3 mm off the true pose in x) and random grasps; returns the object-frame
    grasp (m) of each trial by id."""
    store = cell_typestore()
    Msg = store.types[SPEC.msgtype]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    recorder = CampaignRecorder(root, campaign)
    rng = np.random.default_rng(seed)
    grasps, k = {}, 0
    for name, mode, outcome, n in plan:
        for _ in range(n):
            T_obj = np.eye(4)
            T_obj[:3, 3] = [0.5, 0.0, 0.01]
            T_true = T_obj.copy()
            T_true[0, 3] += 0.003  # the estimate is 3 mm off in x
            T_grasp = np.eye(4)
            T_grasp[:3, :3] = Rotation.from_rotvec(rng.normal(0, 1, 3)).as_matrix()
            T_grasp[:3, 3] = rng.normal(0, 0.05, 3)
            grasps[k] = T_grasp
            pose_valid = outcome != "pose_failed"
            msg = Msg(
                header=Header(stamp=Time(sec=k + 1, nanosec=0), frame_id="world"),
                campaign=campaign, trial_id=k, seed=k, object=name, mode=mode, phase=0,
                outcome=outcome, error_class=error_class(outcome), reason="",
                grasp_valid=pose_valid, grasp_object=_pose(store, T_grasp),
                grasp_world=_pose(store, T_obj @ T_grasp), density=1e-6, rejected=0,
                pose_valid=pose_valid, object_perceived=_pose(store, T_obj), fitness=0.9,
                object_true=_pose(store, T_true), object_true_valid=True, finger_gap_m=0.01,
                hidden_params_json="{}", duration_s=10.0, wall_duration_s=2.0)
            recorder.begin_trial(k, (k + 1) * 10**9, seed=k)
            recorder.write(k, SPEC, (k + 1) * 10**9 + 1,
                           bytes(store.serialize_cdr(msg, SPEC.msgtype)))
            recorder.end_trial(k, outcome, (k + 1) * 10**9 + 2)
            k += 1
    return grasps
