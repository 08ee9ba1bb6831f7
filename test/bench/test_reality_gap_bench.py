"""The reality-gap bench's pieces that need no physics (bench/reality_gap.py): the recorded
gap read back, scaled, and the error and outcome statistics."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from regrasp_cell.sim.reality_gap import load_reality_gap
from regrasp_cell.sim.scene import ring_of_cameras

ROOT = Path(__file__).resolve().parents[2]
_SPEC = importlib.util.spec_from_file_location("reality_gap_bench",
                                               ROOT / "bench" / "reality_gap.py")
bench = importlib.util.module_from_spec(_SPEC)
sys.modules["reality_gap_bench"] = bench
_SPEC.loader.exec_module(bench)


def test_the_recorded_gap_is_read_back_and_scaled() -> None:
    declared = load_reality_gap("reality_gap.yaml", [ROOT / "config"])
    cameras = ring_of_cameras(2)
    gap = declared.draw(7, [c.name for c in cameras],
                        {c.name: c.T_world_camera() for c in cameras})
    record = json.loads(json.dumps(gap.to_dict()))  # as a bag holds it
    again = bench.recorded_gap(record)
    assert again.to_dict() == gap.to_dict() and again.check == gap.check
    assert gap.check is not None and gap.check.accepted
    assert again.cube_com_offset("cube_3") == gap.cube_com_offset("cube_3")
    half = bench.recorded_gap(record, 0.5)
    np.testing.assert_allclose(half.platform_offset, 0.5 * np.array(gap.platform_offset))
    np.testing.assert_allclose(half.camera("cam1").rotvec_rad,
                               0.5 * np.array(gap.camera("cam1").rotvec_rad))
    np.testing.assert_allclose(half.cube_com_offset("cube_3"),
                               0.5 * np.array(gap.cube_com_offset("cube_3")))
    assert half.pad_torsion_m == pytest.approx(0.5 * gap.pad_torsion_m)
    assert half.check is None  # the check judged the recorded errors, not scaled ones
    assert bench.recorded_gap(None) is None


def test_errors_count_only_rows_with_both_states() -> None:
    a = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 1.0], [np.nan] * 3])
    b = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    np.testing.assert_allclose(bench.xy_error(a, b), [1.0, 5.0])
    assert bench.stats(np.array([1.0, 5.0]))[0] == 3.0
    assert np.isnan(bench.stats(np.zeros(0))[0])


def test_the_failed_fraction_counts_unusable_outcomes() -> None:
    counts = {"in_hand/grasped": 6, "in_hand/perception_failed": 1, "platform/lost": 2,
              "platform/pick_failed": 1}
    assert bench.failed_fraction(counts) == pytest.approx(0.2)


def test_the_subset_is_the_sealed_test_sets_first_trials_by_seed() -> None:
    from regrasp_cell.regrasp.sealed import is_test

    nan = np.full(3, np.nan)
    trials = [bench.Trial(seed, nan, nan, nan, True, nan, nan, None)
              for seed in (47, 3, 13, 8, 41, 11, 0, 28, 5, 21)]
    subset = bench.sealed_subset(trials, 2, 0.3)
    test = sorted(t.seed for t in trials if is_test(t.seed, 0.3))
    assert test == [13, 28, 41, 47] and [t.seed for t in subset] == [13, 28]
    assert [t.seed for t in bench.sealed_subset(list(reversed(trials)), 2, 0.3)] == test[:2]


def test_a_saved_baseline_curve_is_read_back(tmp_path: Path) -> None:
    out = tmp_path / "out.txt"
    out.write_text("header\n" + "\n".join(json.dumps(
        {"figure": f"sensitivity_perception_x{k:g}_agreement_vs_noise_ceiling", "ours": v,
         "anchor": 0.9, "unit": "fraction", "ratio": v / 0.9})
        for k, v in ((1.0, 0.8), (0.5, 0.85), (0.0, 0.9))) + "\n")
    assert bench.saved_curve(out) == [(0.0, 0.9), (0.5, 0.85), (1.0, 0.8)]
    png = tmp_path / "curve.png"
    bench.draw_curves({"baseline": bench.saved_curve(out)}, 0.6, png, "3 trials")
    assert png.stat().st_size > 1000
    (tmp_path / "empty.txt").write_text("no figures\n")
    with pytest.raises(SystemExit, match="no sensitivity figures"):
        bench.saved_curve(tmp_path / "empty.txt")


def test_scaled_states_take_the_theta_error_modulo_a_quarter_turn() -> None:
    s = np.array([[10.0, 4.0, np.pi / 4 - 0.01], [0.0, 0.0, 0.1]])
    s_true = np.array([[8.0, 2.0, -np.pi / 4 + 0.01], [1.0, 1.0, 0.0]])
    half = bench.scaled_state(s, s_true, 0.5)
    np.testing.assert_allclose(half[:, :2], [[9.0, 3.0], [0.5, 0.5]])
    # 0.02 rad apart across the fold: half-way is the fold itself, not the cube's centre angle
    assert half[0, 2] == pytest.approx(-np.pi / 4, abs=1e-9)
    assert half[1, 2] == pytest.approx(0.05)
    np.testing.assert_allclose(bench.scaled_state(s, s_true, 0.0), s_true)
    np.testing.assert_allclose(bench.scaled_state(s, s_true, 1.0)[:, :2], s[:, :2])
    assert np.all(np.abs(bench.scaled_state(s, s_true, 2.0)[:, 2]) <= np.pi / 4)
