"""Grasp-and-drop trial records read back from a campaign's bags (paper 001, section 4.2).

The data of the method, kept apart from the report: the density server fits the empirical
densities on `successful_grasps` (the set T' of eq. 10) and the report counts and draws from
`read_trials`.  Poses as 4x4 matrices in m.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from grasp_density import grasp_drop as gd

TRIALS_TOPIC = "/grasp_drop/trials"


@dataclass(frozen=True)
class TrialRow:
    """One recorded grasp-and-drop trial (poses as 4x4, m; None where the trial had none)."""

    trial_id: int
    object: str
    mode: str
    outcome: str
    T_object_grasp: np.ndarray | None
    T_world_perceived: np.ndarray | None
    T_world_true: np.ndarray | None
    wall_duration_s: float
    duration_s: float


def _matrix(pose: object) -> np.ndarray:
    p, q = pose.position, pose.orientation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [p.x, p.y, p.z]
    return T


def read_trials(folder: Path) -> tuple[list[TrialRow], list[str]]:
    """The campaign's trial records in trial order and notes on skipped bags."""
    from regrasp_cell.bagio import read_campaign

    read = read_campaign(folder, topics=[TRIALS_TOPIC])
    rows = []
    for record in read.trials:
        msg = record.first(TRIALS_TOPIC)
        if msg is None:
            read.skipped.append(f"trial {record.trial_id}: no {TRIALS_TOPIC} record")
            continue
        rows.append(TrialRow(
            int(msg.trial_id), msg.object, msg.mode, msg.outcome,
            _matrix(msg.grasp_object) if msg.grasp_valid else None,
            _matrix(msg.object_perceived) if msg.pose_valid else None,
            _matrix(msg.object_true) if msg.object_true_valid else None,
            float(msg.wall_duration_s), float(msg.duration_s)))
    return rows, read.skipped


def successful_grasps(folder: Path, object_name: str, mode: str
                      ) -> tuple[list[np.ndarray], list[str]]:
    """T_object_grasp (m) of the successful trials of one object and mode: the set T' of
    section 4.2 (eq. 10), read back from the campaign's bags; and a note per bag skipped."""
    rows, skipped = read_trials(Path(folder))
    return [r.T_object_grasp for r in rows if r.object == object_name and r.mode == mode
            and r.outcome == gd.Outcome.SUCCESS and r.T_object_grasp is not None], skipped
