"""The scripted sim demonstrator keeps only demonstrations whose grasp lifts the box."""

from __future__ import annotations

import numpy as np
import pytest

from box_grasping.candidates import face_frame
from box_grasping.cli import every_kth_grasp
from box_grasping.cli import main as demo_cli
from box_grasping.demonstrations import (
    Demonstration,
    DemoSpec,
    load_demonstrations,
    protocol,
    save_demonstrations,
)
from box_grasping.sim_demonstrator import DemonstratorConfig, SimDemonstrator

FITS = DemoSpec((60, 45, 30), "+z", "other")      # jaws close across 45 mm
TOO_WIDE = DemoSpec((90, 90, 90), "+z", "short")  # 90 mm across the 80 mm opening
THIN = DemoSpec((90, 30, 15), "+x", "short")      # jaws across 30 mm, 90 mm deep


@pytest.fixture(scope="module")
def run():
    cfg = DemonstratorConfig(seed=3, max_attempts=2)
    with SimDemonstrator(cfg) as sim:
        yield sim.run([FITS, TOO_WIDE, THIN])


def test_keeps_only_lifting_demonstrations(run):
    kept, log = run
    assert {(d.box_dims_m, d.face) for d in kept} == {((0.06, 0.045, 0.03), "+z"),
                                                       ((0.09, 0.03, 0.015), "+x")}
    assert all(d.success and d.source == "synthetic_sim" for d in kept)
    assert all(d.meta["rise_m"] >= 0.8 * 0.15 for d in kept)
    wide = [e for e in log if e.spec == TOO_WIDE]
    assert len(wide) == 2 and not any(e.success for e in wide)
    assert all("approach blocked" in e.reason or "forced open" in e.reason for e in wide)


def test_recorded_pose_is_the_achieved_grasp(run):
    kept, _ = run
    for d in kept:
        T_face_hand = np.linalg.inv(face_frame(np.asarray(d.box_dims_m), d.face, d.side)) @ d.T
        aimed_depth_mm = d.meta["aimed_y"][2]
        # the tracked TCP is where the hand ended up: on the face normal within the noise,
        # at the aimed depth within a few mm (contacts settle the hand)
        assert np.abs(1000 * T_face_hand[:2, 3]).max() < 10.0
        assert abs(1000 * T_face_hand[2, 3] - aimed_depth_mm) < 5.0
        assert abs(abs(T_face_hand[2, 2]) - 1.0) < 0.02  # approach along the normal


def test_cli_trains_the_tree_from_a_demonstrations_file(tmp_path, run):
    kept, _ = run
    rng = np.random.default_rng(0)
    demos = []
    for k in range(8):  # replicate with jitter to get enough boxes for a hold-out split
        for d in kept:
            dims = tuple(np.asarray(d.box_dims_m) * (1 + 0.1 * k))
            demos.append(type(d)(dims, d.face, d.side, d.T, True, d.source, k,
                                 {"jitter": float(rng.normal())}))
    save_demonstrations(tmp_path / "demos.json", demos)
    assert demo_cli(["--demos", str(tmp_path / "demos.json"), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "expert_tree.npz").exists()
    assert len(load_demonstrations(tmp_path / "demos.json")) == 16


def test_the_wide_hand_spans_a_box_the_panda_hand_cannot():
    # jaws across 110 mm: beyond the Panda's 80 mm, within the wide hand's 140 mm stroke
    spec = DemoSpec((110, 60, 40), "+z", "short")
    outcomes = {}
    for hand in ("panda", "panda_wide"):
        cfg = DemonstratorConfig(seed=1, max_attempts=1, hand=hand)
        with SimDemonstrator(cfg) as sim:
            demo, entry = sim.attempt(spec)
            outcomes[hand] = (demo.success, entry.gap_m, entry.reason)
    assert outcomes["panda_wide"][0], outcomes["panda_wide"]
    # the closed jaws rest on the 110 mm box, so their gap is the box's width
    assert outcomes["panda_wide"][1] == pytest.approx(0.110, abs=3e-3)
    assert not outcomes["panda"][0]
    with pytest.raises(ValueError, match="hand must be one of"):
        DemonstratorConfig(hand="softhand").validate()


def test_every_kth_grasp_keeps_the_grasps_a_run_with_that_every_simulates():
    specs = protocol(1)
    T = np.eye(4)
    demos = [Demonstration(tuple(np.asarray(s.box_dims_mm) / 1000.0), s.face, s.side, T, True,
                           "synthetic_sim", k) for s in specs for k in range(2)]
    kept = every_kth_grasp(demos, 2)
    assert len(kept) == 2 * len(specs[::2])
    assert {(d.face, d.side, round(1000 * d.box_dims_m[0])) for d in kept} == {
        (s.face, s.side, s.box_dims_mm[0]) for s in specs[::2]}
