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

from .regrasp_bags import small_campaign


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


def test_replace_folder_leaves_nothing_of_the_earlier_folder(tmp_path):
    from regrasp_cell.regrasp.model_io import replace_folder

    folder = tmp_path / "model"
    folder.mkdir()
    (folder / "platform.npz").write_bytes(b"stale")
    (folder / "platform.json").write_text("{}")
    replace_folder(folder, lambda staging: (staging / "bundle.json").write_text("{}"))
    assert sorted(p.name for p in folder.iterdir()) == ["bundle.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


def test_a_failed_replace_keeps_the_earlier_folder(tmp_path):
    from regrasp_cell.regrasp.model_io import replace_folder

    folder = tmp_path / "model"
    folder.mkdir()
    (folder / "bundle.json").write_text('{"old": true}')

    def half_written(staging):
        (staging / "bundle.json").write_text('{"new": true}')
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        replace_folder(folder, half_written)
    assert json.loads((folder / "bundle.json").read_text()) == {"old": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


def test_a_bundle_refit_without_platform_trials_loads_no_platform_model(tmp_path, monkeypatch):
    """The issue's case: platform files of an earlier model must not come back after a refit
    without platform trials, also when the refit's save stops halfway."""
    from regrasp_cell.regrasp import models as bundle
    from regrasp_cell.regrasp.dataset import PLATFORM
    from regrasp_cell.regrasp.errors import NotFittedError

    fast = {"hand_per_coordinate": False, "platform_per_coordinate": False}
    full = bundle.RegraspModels(**fast).fit(small_campaign(30, [False, False] + [True] * 6, seed=3))
    folder = full.save(tmp_path / "model")
    probe = make_regrasp_data(5, seed=9)
    p_full = full.p_grasped(PLATFORM, probe.s, probe.a)
    partial = bundle.RegraspModels(**fast).fit(small_campaign(30, [False] + [True] * 12, seed=3))
    assert partial.platform is None

    calls = []

    def fails_on_the_second(model, path):
        calls.append(path)
        if len(calls) == 3:  # after the earlier platform files would be gone
            raise OSError("disk full")
        return save_model(model, path)

    monkeypatch.setattr(bundle, "save_model", fails_on_the_second)
    with pytest.raises(OSError, match="disk full"):
        partial.save(folder)
    kept = bundle.RegraspModels.load(folder)
    np.testing.assert_allclose(kept.p_grasped(PLATFORM, probe.s, probe.a), p_full)

    monkeypatch.undo()
    partial.save(folder)
    names = sorted(p.name for p in folder.iterdir())
    assert not [n for n in names if n.startswith("platform.")], names
    with pytest.raises(NotFittedError):
        bundle.RegraspModels.load(folder).p_grasped(PLATFORM, probe.s, probe.a)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]
