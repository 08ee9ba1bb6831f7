"""The grasp-and-drop report on a hand-made campaign: Fig. 15 counts, eq. 17/18, the set T' of
successful grasps read back for the fit, pose errors, figures and the Markdown page."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from grasp_density.data import TrialRow, read_trials, successful_grasps
from grasp_density.grasp_drop_report import fig15, main, pose_errors
from grasp_density.se3_density import SE3Density
from regrasp_cell.testing.grasp_drop_bags import write_grasp_drop_campaign

# (object, mode, outcome, count)
PLAN = [("pan", "initial", "success", 2), ("pan", "initial", "empty", 3),
        ("pan", "initial", "planner_collision", 5), ("pan", "initial", "unreachable", 2),
        ("pan", "empirical", "success", 3), ("pan", "empirical", "dropped", 1),
        ("pan", "empirical", "planner_collision", 1), ("knife", "best", "success", 1),
        ("knife", "best", "collision", 1), ("knife", "best", "pose_failed", 4)]


def test_fig15_counts_and_rates_of_a_hand_made_campaign(tmp_path: Path) -> None:
    grasps = write_grasp_drop_campaign(tmp_path, "hand", PLAN)
    rows, skipped = read_trials(tmp_path / "hand")
    assert skipped == [] and [r.trial_id for r in rows] == list(range(23))
    table = fig15(rows)
    pan_initial = table["pan"]["initial"]
    assert (pan_initial.s, pan_initial.e_r, pan_initial.e_p, pan_initial.uncounted) == (2, 3, 5, 2)
    assert pan_initial.r_rp == pytest.approx(2 / 10)  # eq. 17
    assert pan_initial.r_r == pytest.approx(2 / 5)  # eq. 18
    pan_emp = table["pan"]["empirical"]
    assert pan_emp.r_rp == pytest.approx(3 / 5) and pan_emp.r_r == pytest.approx(3 / 4)
    knife = table["knife"]["best"]
    assert (knife.s, knife.e_r, knife.e_p, knife.uncounted) == (1, 1, 0, 4)
    assert knife.r_rp == pytest.approx(0.5) and knife.r_r == pytest.approx(0.5)
    # T' of section 4.2: the successful initial pan grasps, in the object frame, as written
    found, skipped = successful_grasps(tmp_path / "hand", "pan", "initial")
    assert skipped == []
    assert len(found) == 2
    assert np.allclose(found[0], grasps[0], atol=1e-9) and np.allclose(found[1], grasps[1])


def test_report_cli_writes_table_figures_and_summary(tmp_path: Path, capsys) -> None:
    write_grasp_drop_campaign(tmp_path / "bags", "hand", PLAN)
    models = tmp_path / "models"
    models.mkdir()
    rng = np.random.default_rng(0)
    SE3Density().fit(rng.normal(0, 30, (50, 3)), Rotation.random(50, random_state=1).as_quat()
                     ).save(models / "hand_pan_initial.npz")
    assert main(["hand", "--bag-root", str(tmp_path / "bags"), "--model-folder", str(models)]) == 0
    out = tmp_path / "bags" / "hand" / "report"
    text = (out / "report.md").read_text()
    assert "| pan | initial densities | 2 | 3 | 5 | 0.200 | 0.400 | 2 |" in text
    assert "| knife | best achievable grasp | 1 | 1 | 0 | 0.500 | 0.500 | 4 |" in text
    assert "| pan | 3.0 | 0.0 | 0.0 | 17 |" in text  # 3 mm estimate error, 17 estimates
    assert (out / "fig16_rates.png").stat().st_size > 1000
    assert (out / "projections_pan.png").stat().st_size > 1000
    assert not (out / "projections_knife.png").exists()  # no saved knife density
    summary = json.loads((out / "summary.json").read_text())
    assert summary["table"]["pan"]["empirical"]["r_rp"] == pytest.approx(0.6)
    assert summary["trials"] == 23 and "pan | initial densities" in capsys.readouterr().out


def test_pose_errors_count_the_baskets_half_turn_as_no_error() -> None:
    T_true = np.eye(4)
    T_true[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix()

    def row(name: str, k: int, rotvec_object: list[float]) -> TrialRow:
        T = T_true.copy()
        T[:3, :3] = T_true[:3, :3] @ Rotation.from_rotvec(rotvec_object).as_matrix()
        T[:3, 3] += [0.002, 0.0, 0.0]
        return TrialRow(k, name, "initial", "success", None, T, T_true, 1.0, 1.0)

    half_z, half_x = [0.0, 0.0, np.pi], [np.pi, 0.0, 0.0]
    rows = [row("basket", 0, half_z), row("basket", 1, half_z), row("basket", 2, half_x),
            row("pan", 3, half_z)]
    errors = pose_errors(rows)
    mm, deg, sym, n = errors["basket"]
    assert (n, mm) == (3, pytest.approx(2.0))
    assert deg == pytest.approx(180.0) and sym == pytest.approx(0.0, abs=1e-6)
    # the basket turned upside down is wrong either way; the pan has no symmetry
    assert errors["pan"][1:3] == (pytest.approx(180.0), pytest.approx(180.0))
