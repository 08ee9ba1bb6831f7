"""Explorers: grid coverage, UBO's preference for a broad optimum, state round trips, the run
store across a restart, and bad input."""

import json

import numpy as np
import pytest

from haptic_explore.acquisition import sigma_points
from haptic_explore.errors import BudgetExhaustedError, UnknownRunError
from haptic_explore.explorer import (
    BayesOpt,
    Explorer,
    RunStore,
    UniformGrid,
    UnscentedBayesOpt,
    make_explorer,
)

UNIT = [[0.0, 1.0], [0.0, 1.0]]
NARROW, BROAD = np.array([0.25, 0.7]), np.array([0.7, 0.3])
W_NARROW, W_BROAD = 0.08, 0.2
S_X = np.eye(2) * W_NARROW**2  # input noise as wide as the narrow peak


def two_peaks(x):
    """A tall narrow peak (1.0) and a lower broad one (0.7). Under input noise N(0, S_X) the
    expected values are 1.0 * 0.5 and 0.7 * 0.86: the broad one is the robust optimum."""
    x = np.asarray(x, dtype=float)
    return (1.0 * np.exp(-np.sum((x - NARROW) ** 2, axis=-1) / (2 * W_NARROW**2))
            + 0.7 * np.exp(-np.sum((x - BROAD) ** 2, axis=-1) / (2 * W_BROAD**2)))


def _run(ex, f, n=None):
    for _ in range(ex.n_probes if n is None else n):
        x = ex.ask()
        ex.tell(x, float(f(x)))
    return ex


def test_grid_covers_the_box():
    bounds = [[0.30, 0.50], [1.10, 1.20]]  # 20 cm x 10 cm
    ex = UniformGrid(bounds=bounds, n_probes=50, seed=3)
    pts = []
    while not ex.done:
        x = ex.ask()
        pts.append(x)
        ex.tell(x, 1.0)
    P = np.array(pts)
    assert ex.grid_shape_ == (10, 5)
    assert len({tuple(p) for p in P.round(12)}) == 50
    lo, hi = np.array(bounds).T
    assert np.all((lo <= P) & (hi >= P))
    # every point of the box is within half a cell diagonal of a probe
    rng = np.random.default_rng(0)
    Q = rng.uniform(lo, hi, (5000, 2))
    dist = np.linalg.norm(Q[:, None, :] - P[None, :, :], axis=2).min(axis=1)
    half_diag = 0.5 * np.hypot(0.2 / 10, 0.1 / 5)
    assert dist.max() <= half_diag + 1e-12
    assert dist.max() > 0.8 * half_diag  # and not much better: it is a grid, not a denser set
    with pytest.raises(BudgetExhaustedError):
        ex.ask()


def test_grid_best_point_is_the_best_observation():
    ex = _run(UniformGrid(bounds=UNIT, n_probes=20, seed=1), two_peaks)
    bp = ex.best_point()
    assert bp.observed == pytest.approx(ex.y_.max())
    assert bp.criterion == "best observation"


def test_ubo_prefers_the_broad_optimum_bo_the_narrow_peak():
    bo_on_narrow = 0
    for seed in range(4):
        bo = _run(BayesOpt(bounds=UNIT, seed=seed), two_peaks)
        ubo = _run(UnscentedBayesOpt(bounds=UNIT, input_noise_cov=S_X, seed=seed), two_peaks)
        b, u = bo.best_point(), ubo.best_point()
        bo_on_narrow += int(np.linalg.norm(b.x - NARROW) < 0.03)
        # UBO's recommendation is the broad optimum in every run
        assert np.linalg.norm(u.x - BROAD) < 0.05, (seed, u)
        assert b.criterion == "posterior mean"
        assert u.criterion == "unscented posterior mean"
    # BO finds and recommends the narrow peak in most runs (a tall peak of 8% of the box
    # width can be missed by any 50-probe search)
    assert bo_on_narrow >= 3


def test_ubo_best_point_rejects_the_narrow_summit_even_when_observed():
    # the same observations for both: a grid plus both summits
    g = np.linspace(0.05, 0.95, 7)
    X = np.array([[a, b] for a in g for b in g] + [NARROW.tolist(), BROAD.tolist()])
    bo, ubo = BayesOpt(bounds=UNIT, n_probes=60), UnscentedBayesOpt(
        bounds=UNIT, input_noise_cov=S_X, n_probes=60)
    for x in X:
        bo.tell(x, two_peaks(x))
        ubo.tell(x, two_peaks(x))
    np.testing.assert_allclose(bo.best_point().x, NARROW)
    u = ubo.best_point()
    np.testing.assert_allclose(u.x, BROAD)
    # its score is the sigma-point average of the posterior mean, close to the true average
    P, w = sigma_points(BROAD, S_X, kappa=1.0)
    assert u.score == pytest.approx(w @ two_peaks(P), abs=0.02)
    assert u.observed == pytest.approx(two_peaks(BROAD))


def test_bo_converges_on_a_smooth_function():
    def f(x):
        return 3.0 - (x[0] - 0.62) ** 2 - 2 * (x[1] - 0.31) ** 2

    ex = _run(BayesOpt(bounds=UNIT, n_probes=30, seed=5), f)
    assert 3.0 - ex.best_point().observed < 1e-3


@pytest.mark.parametrize("method", ["grid", "bo", "ubo"])
def test_state_round_trip_continues_identically(method, tmp_path):
    kw = {"input_noise_cov": S_X.tolist()} if method == "ubo" else {}
    n_probes = 24
    ref = make_explorer(method, bounds=UNIT, n_probes=n_probes, seed=11, **kw)
    ex = make_explorer(method, bounds=UNIT, n_probes=n_probes, seed=11, **kw)
    _run(ref, two_peaks, 14)
    _run(ex, two_peaks, 14)
    pending = ex.ask()
    ex.save(tmp_path / "run.json")
    json.loads((tmp_path / "run.json").read_text())  # plain JSON
    restored = Explorer.load(tmp_path / "run.json")
    assert type(restored) is type(ex)
    np.testing.assert_array_equal(restored.ask(), pending)
    np.testing.assert_array_equal(restored.X_, ex.X_)
    for _ in range(n_probes - 14):
        x_ref, x_new = ref.ask(), restored.ask()
        np.testing.assert_allclose(x_new, x_ref, rtol=0, atol=1e-12)
        ref.tell(x_ref, two_peaks(x_ref))
        restored.tell(x_new, two_peaks(x_new))
    np.testing.assert_allclose(restored.best_point().x, ref.best_point().x)


def test_run_store_survives_a_restart_and_rejects_unknown_ids(tmp_path):
    store = RunStore(tmp_path)
    rid = store.create("ubo", bounds=UNIT, input_noise_cov=S_X, n_probes=12, seed=2)
    for _ in range(5):
        x = store.ask(rid)
        store.tell(rid, x, two_peaks(x))
    pending = store.ask(rid)
    store2 = RunStore(tmp_path)  # server restart
    assert store2.run_ids() == [rid]
    np.testing.assert_array_equal(store2.ask(rid), pending)
    assert store2.get(rid).n_observed == 5
    with pytest.raises(UnknownRunError, match="nope"):
        store2.ask("nope")
    with pytest.raises(UnknownRunError):
        store2.tell("nope", [0.5, 0.5], 1.0)
    with pytest.raises(ValueError, match="already exists"):
        store2.create("bo", run_id=rid, bounds=UNIT)
    with pytest.raises(ValueError, match="method"):
        store2.create("random", bounds=UNIT)
    # a damaged file is reported, the other runs still load
    (tmp_path / "broken.json").write_text("{not json")
    store3 = RunStore(tmp_path)
    assert store3.run_ids() == [rid]
    assert "broken" in store3.load_errors
    with pytest.raises(UnknownRunError):
        store3.best("broken")


def test_all_zero_metrics_keep_exploring():
    # early probes often miss the object (fewer than 3 contacts -> Q_v = 0)
    ex = UnscentedBayesOpt(bounds=UNIT, input_noise_cov=S_X, n_probes=16, n_initial=4,
                           seed=np.int64(3))
    seen = []
    while not ex.done:
        x = ex.ask()
        assert np.all((x >= 0) & (x <= 1))
        seen.append(x)
        ex.tell(x, 0.0)
    P = np.array(seen)
    # with a flat posterior the acquisition is pure uncertainty: probes stay spread out
    assert np.min(np.linalg.norm(P[:, None] - P[None], axis=2) + 9 * np.eye(16)) > 0.05
    json.dumps(ex.to_dict())


def test_bad_input_is_rejected_and_the_run_keeps_going():
    ex = BayesOpt(bounds=[[0.3, 0.5], [1.1, 1.2]], n_probes=3)
    with pytest.raises(ValueError, match="outside the bounds"):
        ex.tell([0.6, 1.15], 1.0)
    with pytest.raises(ValueError, match="non-negative"):
        ex.tell([0.4, 1.15], float("nan"))
    with pytest.raises(ValueError, match="non-negative"):
        ex.tell([0.4, 1.15], -0.1)
    with pytest.raises(ValueError, match="coordinates"):
        ex.tell([0.4], 1.0)
    with pytest.raises(ValueError, match="finite"):
        ex.tell([np.nan, 1.15], 1.0)
    assert ex.n_observed == 0
    for _ in range(3):
        ex.tell(ex.ask(), 0.0)  # zero metric (fewer than 3 contacts) is valid
    with pytest.raises(BudgetExhaustedError):
        ex.tell([0.4, 1.15], 1.0)
    with pytest.raises(ValueError, match="bounds"):
        BayesOpt(bounds=[[1.0, 0.0], [0.0, 1.0]]).ask()
    with pytest.raises(ValueError, match="input_noise_cov"):
        UnscentedBayesOpt(bounds=UNIT, input_noise_cov=np.eye(3)).ask()
    with pytest.raises(ValueError, match="n_probes"):
        UniformGrid(bounds=UNIT, n_probes=0).ask()


@pytest.mark.parametrize("method", ["bo", "ubo"])
def test_best_point_does_not_change_later_suggestions(method):
    """Asking for the best after every tell (also during the initial design, where no
    suggestion fits a GP) leaves every later probe exactly as in a run nobody asked."""
    params = {"bounds": UNIT, "n_probes": 18, "n_initial": 5, "seed": 7}
    if method == "ubo":
        params["input_noise_cov"] = S_X
    quiet, asked = make_explorer(method, **params), make_explorer(method, **params)
    bests = []
    for _ in range(18):
        xq, xa = quiet.ask(), asked.ask()
        np.testing.assert_array_equal(xq, xa)
        quiet.tell(xq, float(two_peaks(xq)))
        asked.tell(xa, float(two_peaks(xa)))
        bests.append(asked.best_point())
    # and the best itself is the same as the quiet run's (computed last, on its own fit)
    final = quiet.best_point()
    np.testing.assert_array_equal(final.x, bests[-1].x)
    assert final.score == pytest.approx(bests[-1].score, rel=1e-12)
    assert quiet.to_dict() == asked.to_dict()


def test_run_ids_are_length_limited_and_a_failed_create_leaves_no_run(tmp_path) -> None:
    from haptic_explore.explorer import MAX_RUN_ID_LENGTH, RunStore

    store = RunStore(tmp_path)
    bounds = [[0.0, 1.0], [0.0, 1.0]]
    with pytest.raises(ValueError, match=f"run_id must be at most {MAX_RUN_ID_LENGTH}"):
        store.create("grid", run_id="r" * 300, bounds=bounds, n_probes=4)
    assert store.create("grid", run_id="r" * MAX_RUN_ID_LENGTH, bounds=bounds, n_probes=4)
    (tmp_path / "taken.json").mkdir()  # the run's file cannot be written
    with pytest.raises(OSError):
        store.create("grid", run_id="taken", bounds=bounds, n_probes=4)
    assert store.run_ids() == ["r" * MAX_RUN_ID_LENGTH]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r" * MAX_RUN_ID_LENGTH + ".json",
                                                          "taken.json"]
