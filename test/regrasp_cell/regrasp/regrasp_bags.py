"""Helper for tests: write synthetic regrasp trials as RegraspTrial messages into a campaign."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from regrasp_cell.bagio import CampaignRecorder, TopicSpec
from regrasp_cell.bagio.typestore import cell_typestore
from regrasp_cell.regrasp.synthetic import make_regrasp_data

TRIALS = TopicSpec("/regrasp/trials", "regrasp_cell_interfaces/msg/RegraspTrial")


def write_regrasp_campaign(
    root: Path, campaign: str, n: int, *, seed: int, n_platform: int = 0
) -> None:
    """n in-hand trials from make_regrasp_data and n_platform platform trials, one bag each."""
    store = cell_typestore()
    RegraspTrial = store.types[TRIALS.msgtype]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    data = make_regrasp_data(n, seed=seed)
    rng = np.random.default_rng(seed + 1)
    recorder = CampaignRecorder(root, campaign)
    for k in range(n + n_platform):
        platform = k >= n
        if platform:
            s = np.array([rng.normal(0, 4), rng.normal(30, 4), rng.uniform(-0.7, 0.7)])
            a = np.array([rng.uniform(0, 40), rng.uniform(10, 40), rng.uniform(0, 1.5)])
            grasped = bool(abs(a[0] - s[1]) < 12)
            s_next = np.array([s[1] - a[0], a[1] - 25.0, 0.2 * a[2]]) + rng.normal(0, 1, 3) * [
                1.0, 1.0, 0.02
            ]
            valid = grasped
        else:
            s, a, grasped = data.s[k], data.a[k], bool(data.grasped[k])
            s_next, valid = data.s_next[k], grasped
        message = RegraspTrial(
            header=Header(stamp=Time(sec=k, nanosec=0), frame_id="world"),
            campaign=campaign, trial_id=k, seed=k, condition=int(platform),
            s=np.asarray(s, float), a=np.asarray(a, float), grasped=grasped,
            s_next_valid=valid, s_next=np.asarray(s_next, float),
            outcome="grasped" if grasped else "dropped", reason="",
            fitness_before=0.9, fitness_after=0.9, s_true=np.asarray(s, float),
            s_next_true=np.asarray(s_next, float), s_next_true_valid=valid,
            hidden_params_json="{}", duration_s=1.0, wall_duration_s=0.1,
        )
        recorder.begin_trial(k, k * 10**9, seed=k)
        cdr = bytes(store.serialize_cdr(message, TRIALS.msgtype))
        recorder.write(k, TRIALS, k * 10**9 + 1, cdr)
        recorder.end_trial(k, message.outcome, k * 10**9 + 2)
