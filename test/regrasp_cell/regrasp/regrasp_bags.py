"""Helpers for tests: synthetic regrasp trials as RegraspTrial messages in a campaign, and
small in-memory campaigns (RegraspDataset) with chosen outcomes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from regrasp_cell.bagio import CampaignRecorder, TopicSpec
from regrasp_cell.bagio.typestore import cell_typestore
from regrasp_cell.regrasp.dataset import RegraspDataset
from regrasp_cell.regrasp.synthetic import make_regrasp_data
from regrasp_cell.regrasp.validation import VARIANTS

TRIALS = TopicSpec("/regrasp/trials", "regrasp_cell_interfaces/msg/RegraspTrial")
EVENTS = TopicSpec("/trial_events", "regrasp_cell_interfaces/msg/TrialEvent")
CHEAP_VARIANTS = {name: VARIANTS[name] for name in ("III.B (likelihood, h1 h2)",
                                                    "posterior, h1 h2")}
"""Two of the report's classifier variants (two bandwidths each): the same choice by
cross-validation in a fraction of the time of the per-coordinate one."""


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
            outcome="grasped" if grasped else "on_platform", reason="",
            fitness_before=0.9, fitness_after=0.9, s_true=np.asarray(s, float),
            s_next_true=np.asarray(s_next, float), s_next_true_valid=valid,
            hidden_params_json="{}", duration_s=1.0, wall_duration_s=0.1,
        )
        recorder.begin_trial(k, k * 10**9, seed=k)
        cdr = bytes(store.serialize_cdr(message, TRIALS.msgtype))
        recorder.write(k, TRIALS, k * 10**9 + 1, cdr)
        recorder.end_trial(k, message.outcome, k * 10**9 + 2)


def small_campaign(n_hand: int, platform: list[bool] | tuple[bool, ...] = (), *, seed: int = 0,
                   hand_grasped: list[bool] | None = None,
                   hand_s_next_valid: list[bool] | None = None) -> RegraspDataset:
    """n_hand in-hand trials of make_regrasp_data (their outcomes, or hand_grasped) and one
    platform trial per entry of `platform` (its outcome), in memory, no physics. s' is measured
    on grasped trials (in hand: where hand_s_next_valid says, if given)."""
    syn = make_regrasp_data(n_hand, seed=seed)
    rng = np.random.default_rng(seed + 1)
    n_p = len(platform)
    s_p = np.column_stack([rng.normal(0, 4, n_p), rng.normal(30, 4, n_p),
                           rng.uniform(-0.7, 0.7, n_p)])
    a_p = np.column_stack([rng.uniform(0, 40, n_p), rng.uniform(10, 40, n_p),
                           rng.uniform(0, 1.5, n_p)])
    sn_p = np.column_stack([s_p[:, 1] - a_p[:, 0], a_p[:, 1] - 25.0, 0.2 * a_p[:, 2]])
    g_h = syn.grasped if hand_grasped is None else np.asarray(hand_grasped, dtype=bool)
    assert g_h.shape == (n_hand,)
    valid_h = g_h if hand_s_next_valid is None else np.asarray(hand_s_next_valid, dtype=bool)
    grasped = np.concatenate([g_h, np.asarray(platform, dtype=bool)])
    s = np.vstack([syn.s, s_p])
    s_next = np.vstack([syn.s_next, sn_p])
    valid = np.concatenate([valid_h & g_h, np.asarray(platform, dtype=bool)])
    n = len(grasped)
    return RegraspDataset(
        condition=np.r_[np.zeros(n_hand, dtype=int), np.ones(n_p, dtype=int)], s=s,
        a=np.vstack([syn.a, a_p]), grasped=grasped, s_next=s_next, s_next_valid=valid,
        s_true=s.copy(), s_next_true=s_next.copy(), s_next_true_valid=valid.copy(),
        trial_id=np.arange(n), seed=np.arange(n), campaign=["small"] * n,
        outcome=["grasped" if g else "on_platform" for g in grasped])


def write_dataset_campaign(root: Path, campaign: str, data: RegraspDataset, *,
                           start_reasons: list[str] | None = None) -> None:
    """Every trial of `data` as a RegraspTrial message in its own bag of a new campaign (its
    seed: the trial id); with start_reasons, each bag also holds a TRIAL_STARTED event with
    that reason, as the runner records it."""
    store = cell_typestore()
    RegraspTrial = store.types[TRIALS.msgtype]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    recorder = CampaignRecorder(root, campaign)
    for k in range(len(data)):
        message = RegraspTrial(
            header=Header(stamp=Time(sec=k, nanosec=0), frame_id="world"),
            campaign=campaign, trial_id=k, seed=k, condition=int(data.condition[k]),
            s=np.asarray(data.s[k], float), a=np.asarray(data.a[k], float),
            grasped=bool(data.grasped[k]), s_next_valid=bool(data.s_next_valid[k]),
            s_next=np.asarray(data.s_next[k], float), outcome=data.outcome[k], reason="",
            fitness_before=0.9, fitness_after=0.9, s_true=np.asarray(data.s_true[k], float),
            s_next_true=np.asarray(data.s_next_true[k], float),
            s_next_true_valid=bool(data.s_next_true_valid[k]),
            hidden_params_json="{}", duration_s=1.0, wall_duration_s=0.1,
        )
        recorder.begin_trial(k, k * 10**9, seed=k)
        if start_reasons is not None:
            TrialEvent = store.types[EVENTS.msgtype]
            event = TrialEvent(stamp=Time(sec=k, nanosec=0), cell="regrasp", campaign=campaign,
                               trial_id=k, kind=0, state="", outcome="",
                               reason=start_reasons[k], seed=k, runner_id="r", sequence=k)
            recorder.write(k, EVENTS, k * 10**9, bytes(store.serialize_cdr(event,
                                                                           EVENTS.msgtype)))
        cdr = bytes(store.serialize_cdr(message, TRIALS.msgtype))
        recorder.write(k, TRIALS, k * 10**9 + 1, cdr)
        recorder.end_trial(k, message.outcome, k * 10**9 + 2)
