"""Report writer: files exist and the numbers are the evaluation functions' numbers."""

import json

import numpy as np
import pytest

from regrasp_cell.regrasp import ConditionalKDE, GeometricModel, KDEBayesClassifier
from regrasp_cell.regrasp.evaluation import accuracy, mean_pose_error
from regrasp_cell.regrasp.report import ConditionResult, density_example, write_report
from regrasp_cell.regrasp.synthetic import make_regrasp_data


def test_report_files_and_numbers(tmp_path):
    d = make_regrasp_data(500, seed=8)
    tr, te = slice(0, 350), slice(350, 500)
    clf = KDEBayesClassifier().fit(d.s[tr], d.a[tr], d.grasped[tr])
    g = d.grasped[tr]
    cond = ConditionalKDE(bandwidth=[2.0, 3.0, 5.0]).fit(d.s[tr][g], d.a[tr][g],
                                                        d.s_next[tr][g])
    geo = GeometricModel(c_mm=20.0, g_mm=14.0)
    y = d.grasped[te]
    s, a = d.s[te], d.a[te]
    p = clf.predict_proba(s, a)
    res = ConditionResult(
        "in hand", y, {"data-driven": p, "geometric": geo.predict_proba(s, a)},
        s_true=d.s_next[te][y],
        s_pred={"data-driven": cond.predict(s[y], a[y], kind="mean"),
                "geometric": geo.predict_s_next(s[y], a[y])},
        majority_grasped=False)
    i = int(np.flatnonzero(y)[0])
    dens = density_example(cond, s[i], a[i], d.s_next[te][i], n_grid=30, n_theta=16)
    md = write_report([res], tmp_path, density=dens)
    for name in ("fig5_calibration", "fig6_precision_recall", "fig7_error_histogram",
                 "fig8_error_cumulative", "fig9_density"):
        f = tmp_path / f"{name}.png"
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"({name}.png)" in md.read_text()
    summ = json.loads((tmp_path / "summary.json").read_text())
    assert summ["table_i_accuracy"]["in hand"]["data-driven"] == accuracy(y, p)
    assert summ["table_i_accuracy"]["in hand"]["majority class"] == pytest.approx(1 - y.mean())
    assert "| in hand |" in md.read_text() and "majority class" in md.read_text()
    # the majority row has its interval and its paired comparison like every other model
    low, high = summ["table_i_interval"]["in hand"]["majority class"]
    assert low < 1 - y.mean() < high and high - low < 0.2
    assert "majority class" in summ["evidence"]["in hand"]["accuracy_difference"]
    assert summ["table_ii_mean_pose_error_mm"]["in hand"]["geometric"] == mean_pose_error(
        geo.predict_s_next(s[y], a[y]), d.s_next[te][y])
    assert "Table I" in md.read_text()
    evidence = summ["evidence"]["in hand"]
    diff = evidence["accuracy_difference"]["geometric"]
    expected = accuracy(y, p) - accuracy(y, geo.predict_proba(s, a))
    assert diff["difference"] == pytest.approx(expected)
    assert diff["low"] <= diff["difference"] <= diff["high"]
    assert 0.0 <= evidence["calibration_test"]["p_value"] <= 1.0
    text = md.read_text()
    assert "## Evidence" in text and "| in hand | geometric |" in text
