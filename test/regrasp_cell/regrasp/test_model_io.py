"""Save/load round trip (npz + json, no pickle)."""

import json

import numpy as np
import pytest

from regrasp_cell.regrasp import (
    ConditionalKDE,
    KDEBayesClassifier,
    RegraspModelError,
    load_model,
    save_model,
)
from regrasp_cell.regrasp.synthetic import make_regrasp_data


def test_round_trip_both_models(tmp_path):
    d = make_regrasp_data(300, seed=2)
    clf = KDEBayesClassifier().fit(d.s, d.a, d.grasped)
    g = d.grasped
    cond = ConditionalKDE(bandwidth=[2.0, 3.0, 5.0]).fit(d.s[g], d.a[g], d.s_next[g])
    npz, js = save_model(clf, tmp_path / "clf")
    save_model(cond, tmp_path / "sub" / "cond.npz")
    assert npz.exists() and js.exists()
    json.loads(js.read_text())
    with np.load(npz, allow_pickle=False) as f:
        assert "bandwidth" in f.files
    clf2 = load_model(tmp_path / "clf")
    cond2 = load_model(tmp_path / "sub" / "cond.json")
    q = make_regrasp_data(20, seed=3)
    np.testing.assert_array_equal(clf2.predict_proba(q.s, q.a), clf.predict_proba(q.s, q.a))
    np.testing.assert_array_equal(clf2.bandwidth_, clf.bandwidth_)
    np.testing.assert_array_equal(cond2.pdf(q.s_next, q.s, q.a), cond.pdf(q.s_next, q.s, q.a))
    np.testing.assert_array_equal(cond2.mean(q.s, q.a), cond.mean(q.s, q.a))
    assert cond2.cv_score_ == cond.cv_score_


def test_load_errors(tmp_path):
    with pytest.raises(RegraspModelError, match="cannot read"):
        load_model(tmp_path / "missing")
    d = make_regrasp_data(60, seed=2)
    _, js = save_model(KDEBayesClassifier().fit(d.s, d.a, d.grasped), tmp_path / "m")
    meta = json.loads(js.read_text())
    meta["type"] = "Other"
    js.write_text(json.dumps(meta))
    with pytest.raises(RegraspModelError, match="unknown model format"):
        load_model(tmp_path / "m")
