"""regrasp_model_server through ROS: fit from bags, predict, status, and its refusals."""

from __future__ import annotations

import json
import math
import re
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import FitRegrasp, PredictRegrasp
from std_srvs.srv import Trigger

from regrasp_cell.nodes.regrasp_model_server import ModelServerConfig, RegraspModelServer
from regrasp_cell.regrasp.dataset import read_campaigns
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.synthetic import make_regrasp_data

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "regrasp"))
from regrasp_bags import small_campaign, write_dataset_campaign, write_regrasp_campaign

REPO = Path(__file__).resolve().parents[3]


def server(ros, root: Path, model_path: Path | None = None, **overrides) -> RegraspModelServer:
    model = model_path if model_path is not None else root / "models" / "regrasp"
    return ros.add(
        RegraspModelServer(
            context=ros.context,
            parameter_overrides=[
                Parameter("bag_root", value=str(root)),
                Parameter("model_path", value=str(model)),
                *(Parameter(name, value=value) for name, value in overrides.items()),
            ],
        )
    )


@pytest.fixture(scope="module")
def fitted_model(tmp_path_factory) -> Path:
    """A model fitted once (without ROS) for the query tests."""
    root = tmp_path_factory.mktemp("fitted")
    write_regrasp_campaign(root, "camp", 60, seed=5)
    data, _ = read_campaigns([root / "camp"])
    return RegraspModels().fit(data).save(root / "model")


def clients(ros):
    node = ros.node("user")
    return (
        node.create_client(FitRegrasp, "/regrasp_model_server/fit"),
        node.create_client(PredictRegrasp, "/regrasp_model_server/predict"),
        node.create_client(Trigger, "/regrasp_model_server/status"),
    )


def predict_request(n: int, seed: int = 7, **fields) -> PredictRegrasp.Request:
    probe = make_regrasp_data(n, seed=seed)
    return PredictRegrasp.Request(
        condition=PredictRegrasp.Request.IN_HAND,
        states=probe.s.ravel().tolist(),
        actions=probe.a.ravel().tolist(),
        **fields,
    )


@pytest.mark.timeout(120)
def test_fit_predict_status_and_reload(ros, tmp_path: Path) -> None:
    write_regrasp_campaign(tmp_path, "camp", 200, seed=1, n_platform=40)
    server(ros, tmp_path)
    fit, predict, status = clients(ros)
    assert not ros.call(predict, predict_request(3)).success  # nothing loaded yet
    answer = ros.call(fit, FitRegrasp.Request(campaigns=["camp"]), timeout_s=90)
    assert answer.success, answer.message
    assert answer.trials_used == 240 and answer.n_platform == 40
    assert answer.n_grasped + answer.n_dropped == 200
    assert len(answer.conditional_bandwidths_mm) == 3
    info = json.loads(ros.call(status, Trigger.Request()).message)
    names = info["extra"]["classifier_bandwidth_names"]
    assert len(names) == len(answer.classifier_bandwidths_mm)
    assert len(names) == (12 if info["extra"]["in_hand_per_coordinate"] else 4)
    assert ("one bandwidth per coordinate" if info["extra"]["in_hand_per_coordinate"]
            else "h1, h2") in answer.message
    assert all(h > 0 for h in answer.conditional_bandwidths_mm)

    result = ros.call(predict, predict_request(5, grid_size=8, n_samples=16, with_mean=True,
                                               with_mode=True))
    assert result.success, result.message
    assert result.message == "5 queries: p_grasped, with_mean, with_mode, grid_size, n_samples"
    assert len(result.p_grasped) == 5 and all(0 <= p <= 1 for p in result.p_grasped)
    assert len(result.s_next_mean) == len(result.s_next_mode) == 15
    assert len(result.grid_density) == 5 * 8**3 and min(result.grid_density) >= 0
    assert len(result.samples) == 5 * 16 * 3
    only_p = ros.call(predict, predict_request(5))
    assert only_p.success and only_p.message == "5 queries: p_grasped"
    assert not (only_p.s_next_mean or only_p.s_next_mode or only_p.samples)
    np.testing.assert_allclose(only_p.p_grasped, result.p_grasped, rtol=1e-12)
    # the platform condition's s' is answered too, from the platform model of s'
    platform = predict_request(4, with_mean=True, with_mode=True, n_samples=50)
    platform.condition = PredictRegrasp.Request.PLATFORM
    answer = ros.call(predict, platform)
    assert answer.success, answer.message
    node = ros.nodes[0]
    s, a = np.reshape(platform.states, (-1, 3)), np.reshape(platform.actions, (-1, 3))
    np.testing.assert_allclose(answer.s_next_mean,
                               node.models.platform_conditional.mean(s, a).ravel(), rtol=1e-12)
    assert len(answer.s_next_mode) == 12
    theta = np.reshape(answer.samples, (-1, 3))[:, 2]
    assert np.all((-math.pi / 4 <= theta) & (theta < math.pi / 4))

    info = json.loads(ros.call(status, Trigger.Request()).message)
    assert info["loaded"] and info["trials_used"] == 240

    # a new server loads the saved model at start and answers the same
    ros.executor.remove_node(ros.nodes[0])
    ros.nodes[0].destroy_node()
    ros.nodes.pop(0)
    server(ros, tmp_path)
    again = ros.call(predict, predict_request(5, grid_size=8, n_samples=16))
    np.testing.assert_allclose(again.p_grasped, result.p_grasped)


@pytest.mark.timeout(120)
def test_queries_are_answered_while_a_fit_runs_and_a_failed_fit_keeps_the_model(
    ros, tmp_path: Path
) -> None:
    write_regrasp_campaign(tmp_path, "small", 80, seed=2)
    write_regrasp_campaign(tmp_path, "big", 500, seed=3)
    server(ros, tmp_path)
    fit, predict, _ = clients(ros)
    assert ros.call(fit, FitRegrasp.Request(campaigns=["small"]), timeout_s=60).success
    before = ros.call(predict, predict_request(4)).p_grasped

    pending = fit.call_async(FitRegrasp.Request(campaigns=["big"]))
    query = predict.call_async(predict_request(4))
    assert ros.spin_until(query.done, timeout_s=60)
    assert not pending.done(), "the fit finished before the query: the test shows nothing"
    np.testing.assert_allclose(query.result().p_grasped, before)
    assert ros.spin_until(pending.done, timeout_s=100) and pending.result().success

    failed = ros.call(fit, FitRegrasp.Request(campaigns=["small"], holdout_fraction=1.5))
    assert not failed.success and "holdout_fraction" in failed.message
    assert ros.call(predict, predict_request(4)).success


@pytest.mark.parametrize(
    ("campaigns", "text"),
    [([], "campaigns"), (["../etc"], "campaign"), (["missing"], "not a campaign folder")],
)
def test_fit_refuses_paths_outside_the_bag_root(ros, tmp_path: Path, campaigns, text) -> None:
    server(ros, tmp_path / "root")
    (tmp_path / "root").mkdir()
    fit, _, _ = clients(ros)
    answer = ros.call(fit, FitRegrasp.Request(campaigns=campaigns))
    assert not answer.success and text in answer.message


def test_fit_on_one_class_fails_and_says_why(ros, tmp_path: Path) -> None:
    from regrasp_cell.bagio import CampaignRecorder

    CampaignRecorder(tmp_path, "empty")
    server(ros, tmp_path)
    fit, _, _ = clients(ros)
    answer = ros.call(fit, FitRegrasp.Request(campaigns=["empty"]))
    assert not answer.success and "no in-hand trials" in answer.message


@pytest.mark.timeout(120)
def test_a_partial_fit_serves_what_was_fitted_and_says_why_not_the_rest(
    ros, tmp_path: Path
) -> None:
    # one platform failure among 13 platform trials: no platform classifier (the issue)
    write_dataset_campaign(tmp_path, "few", small_campaign(40, [False] + [True] * 12, seed=3))
    write_dataset_campaign(tmp_path, "one_class", small_campaign(12, hand_grasped=[True] * 12))
    server(ros, tmp_path)
    fit, predict, status = clients(ros)
    answer = ros.call(fit, FitRegrasp.Request(campaigns=["few"], holdout_fraction=0.2),
                      timeout_s=90)
    assert answer.success, answer.message
    why = (r"platform classifier not fitted: \d failures? and \d+ successes among the training "
           r"trials, needs at least 2 of each")
    assert "platform classifier: not fitted" in answer.message
    assert re.search(why, answer.message), answer.message
    assert answer.n_platform == answer.trials_used - answer.n_grasped - answer.n_dropped > 0
    assert len(answer.classifier_bandwidths_mm) > 0 and len(answer.conditional_bandwidths_mm) == 3

    hand = ros.call(predict, predict_request(3, n_samples=4, with_mean=True))
    assert hand.success and len(hand.p_grasped) == 3 and len(hand.s_next_mean) == 9
    platform = predict_request(3)
    platform.condition = PredictRegrasp.Request.PLATFORM
    refused = ros.call(predict, platform)
    assert not refused.success and refused.message.startswith("condition: ")
    assert re.search(why, refused.message), refused.message
    info = json.loads(ros.call(status, Trigger.Request()).message)
    assert info["fitted"] == ["in_hand", "conditional", "platform_conditional"]
    (reason,) = info["not_fitted"]
    assert re.search(why, reason) and not info["models"]["platform"]["fitted"]
    assert info["models"]["platform"]["minimum"] == 2

    # nothing fittable: the fit fails naming the counts and the partial model stays
    failed = ros.call(fit, FitRegrasp.Request(campaigns=["one_class"]), timeout_s=60)
    assert not failed.success and "previous model kept: nothing to predict with" in failed.message
    assert "0 failures and 12 successes" in failed.message
    assert ros.call(predict, predict_request(2)).success

    # a new server loads the partial bundle and refuses the platform the same way
    ros.executor.remove_node(ros.nodes[0])
    ros.nodes[0].destroy_node()
    ros.nodes.pop(0)
    server(ros, tmp_path)
    again = ros.call(predict, platform)
    assert not again.success and again.message == refused.message
    assert ros.call(predict, predict_request(3)).success


def test_without_a_model_of_s_prime_p_grasped_is_answered_and_s_prime_refused_saying_why(
    ros, tmp_path: Path
) -> None:
    # two grasped in-hand trials: a classifier, but too few for P(s' | s, a, grasped)
    data = small_campaign(7, [False] * 2 + [True] * 2, hand_grasped=[True] * 2 + [False] * 5)
    model = RegraspModels(hand_per_coordinate=False, platform_per_coordinate=False).fit(data)
    assert model.conditional is None
    server(ros, tmp_path, model.save(tmp_path / "model"))
    _, predict, _ = clients(ros)
    answer = ros.call(predict, predict_request(2))
    assert answer.success and len(answer.p_grasped) == 2 and len(answer.s_next_mean) == 0
    refused = ros.call(predict, predict_request(2, with_mean=True, n_samples=3))
    assert not refused.success
    assert refused.message.startswith("with_mean, n_samples: condition: in-hand s' model not "
                                      "fitted: 2 grasped trials"), refused.message
    assert "needs at least 3" in refused.message


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"states": [0.0, float("nan"), 0.1]}, "states"),
        ({"states": [0.0, 1.0]}, "states"),
        ({"actions": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]}, "states and actions"),
        ({"states": [0.0, 0.0, math.pi / 2]}, "theta"),
        ({"condition": 7}, "condition"),
        ({"grid_size": 1000}, "grid_size"),
    ],
)
def test_bad_queries_name_the_field(
    ros, tmp_path: Path, fitted_model: Path, change: dict, field: str
) -> None:
    server(ros, tmp_path, fitted_model)
    _, predict, _ = clients(ros)
    request = predict_request(1)
    for key, value in change.items():
        setattr(request, key, value)
    answer = ros.call(predict, request)
    assert not answer.success and field in answer.message
    assert ros.call(predict, predict_request(1)).success


def test_config_refuses_bad_classifier_options_naming_them() -> None:
    with pytest.raises(ValueError, match="hand_criterion"):
        ModelServerConfig(hand_criterion="brier")
    with pytest.raises(ValueError, match="per_coordinate_min_class_trials"):
        ModelServerConfig(per_coordinate_min_class_trials=-1)
    assert ModelServerConfig().per_coordinate_min_class_trials == 100


@pytest.mark.timeout(120)
def test_fit_reads_nothing_outside_the_bag_root_and_names_what_it_skipped(
        ros, tmp_path: Path) -> None:
    """The issue's case: trials read from outside bag_root through a symlinked campaign folder,
    symlinked trial folders and absolute `bag` paths in index.jsonl."""
    root, outside = tmp_path / "root", tmp_path / "outside"
    write_regrasp_campaign(outside, "foreign", 12, seed=2)
    root.mkdir()
    (root / "linked").symlink_to(outside / "foreign")
    write_regrasp_campaign(root, "camp", 40, seed=5)
    folder = root / "camp"
    index = [json.loads(line) for line in (folder / "index.jsonl").read_text().splitlines()]
    foreign = outside / "foreign" / index[1]["bag"]
    index[0]["bag"] = str(foreign)
    index[1]["bag"] = "../" + index[1]["bag"]
    (folder / "index.jsonl").write_text("".join(json.dumps(e) + "\n" for e in index))
    server(ros, root)
    fit, _, _ = clients(ros)
    refused = ros.call(fit, FitRegrasp.Request(campaigns=["linked"]))
    assert not refused.success and "outside" in refused.message, refused.message
    answer = ros.call(fit, FitRegrasp.Request(campaigns=["camp"]), timeout_s=90)
    assert answer.success, answer.message
    assert answer.trials_used == 38
    assert "skipped 2 bags: trial 0: bag " + repr(str(foreign)) in answer.message
    assert "trial 1: bag '../" in answer.message and "outside" in answer.message


@pytest.mark.parametrize(
    ("rows", "fields", "limit"),
    [
        (5, {"grid_size": 8}, "max_grid_cells"),  # 5 x 512 cells
        (5, {"n_samples": 100}, "max_sample_draws"),  # 500 samples
    ],
)
def test_rows_times_grid_cells_or_samples_over_their_limit_are_refused_naming_it(
    ros, tmp_path: Path, fitted_model: Path, rows: int, fields: dict, limit: str
) -> None:
    server(ros, tmp_path, fitted_model, max_grid_cells=2000, max_sample_draws=400)
    _, predict, _ = clients(ros)
    answer = ros.call(predict, predict_request(rows, **fields))
    assert not answer.success and limit in answer.message, answer.message
    fewer = ros.call(predict, predict_request(3, **fields))  # 1536 cells, 300 samples
    assert fewer.success, fewer.message


def test_limits_set_at_run_time_bound_the_next_predict(
    ros, tmp_path: Path, fitted_model: Path
) -> None:
    from rcl_interfaces.srv import SetParameters

    node = server(ros, tmp_path, fitted_model)
    _, predict, _ = clients(ros)
    setter = ros.node("ros2_param").create_client(
        SetParameters, "/regrasp_model_server/set_parameters")

    def set_limit(name: str, value: int) -> bool:
        [done] = ros.call(setter, SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()])).results
        return done.successful

    assert ros.call(predict, predict_request(3)).success
    assert set_limit("max_batch", 2) and node.config.max_batch == 2
    answer = ros.call(predict, predict_request(3))
    assert not answer.success and answer.message == "states: 3 rows exceed max_batch 2"
    assert ros.call(predict, predict_request(2)).success
    assert not set_limit("max_batch", 0) and node.config.max_batch == 2


@pytest.mark.timeout(120)
def test_a_small_predict_is_answered_while_a_large_one_runs(
    ros, tmp_path: Path, fitted_model: Path
) -> None:
    """The large predict is held inside its computation (an event) until the small one, sent
    once the large one has started, has been answered; its numbers are then those of the whole
    batch at once, computed in blocks of rows_per_step rows."""
    node = server(ros, tmp_path, fitted_model, rows_per_step=7)
    models = node.models
    started, release = threading.Event(), threading.Event()
    p_grasped = models.p_grasped

    def held(condition, s, a):
        if len(s) > 1:
            started.set()
            release.wait(timeout=30.0)  # a backstop only: the test sets it
        return p_grasped(condition, s, a)

    models.p_grasped = held
    user = ros.node("user")
    large_client = user.create_client(PredictRegrasp, "/regrasp_model_server/predict")
    small_client = user.create_client(PredictRegrasp, "/regrasp_model_server/predict")
    assert ros.spin_until(lambda: large_client.service_is_ready()
                          and small_client.service_is_ready())
    large_request = predict_request(100, seed=3, with_mean=True, with_mode=True)
    large = large_client.call_async(large_request)
    assert ros.spin_until(started.is_set)
    small = small_client.call_async(predict_request(1))
    assert ros.spin_until(small.done)
    assert small.result().success and not large.done()
    release.set()
    assert ros.spin_until(large.done, timeout_s=60)
    answer = large.result()
    assert answer.success, answer.message
    s = np.reshape(large_request.states, (-1, 3))
    a = np.reshape(large_request.actions, (-1, 3))
    mean, mode = models.s_next(s, a)
    np.testing.assert_allclose(answer.p_grasped, p_grasped(0, s, a), rtol=1e-12, atol=0)
    np.testing.assert_allclose(answer.s_next_mean, mean.ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(answer.s_next_mode, mode.ravel())


@pytest.mark.timeout(120)
def test_a_grid_and_samples_from_the_worker_equal_the_model_s(
    ros, tmp_path: Path, fitted_model: Path
) -> None:
    node = server(ros, tmp_path, fitted_model)
    _, predict, _ = clients(ros)
    request = predict_request(2, grid_size=9, n_samples=5)
    answer = ros.call(predict, request)
    assert answer.success, answer.message
    s = np.reshape(request.states, (-1, 3))
    a = np.reshape(request.actions, (-1, 3))
    axes = (answer.grid_x_mm, answer.grid_y_mm, answer.grid_theta_rad)
    model = node.models.conditional
    whole = np.concatenate([model.pdf_grid(s[i : i + 1], a[i : i + 1], axes).ravel()
                            for i in range(2)])
    np.testing.assert_allclose(answer.grid_density, whole, rtol=1e-12, atol=0)
    rng = np.random.default_rng(node.config.seed)
    drawn = np.concatenate([model.fold(model.sample(s[i : i + 1], a[i : i + 1], 5, rng))
                            for i in range(2)])
    np.testing.assert_array_equal(answer.samples, drawn.ravel())


def test_the_parameter_file_sets_the_limits_and_bad_limits_stop_the_node(ros) -> None:
    values = yaml.safe_load((REPO / "config" / "regrasp_model_server.yaml").read_text())
    params = values["regrasp_model_server"]["ros__parameters"]
    node = ros.add(RegraspModelServer(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()]))
    assert {k: getattr(node.config, k) for k in params} == params
    for name in ("max_grid_cells", "max_sample_draws", "inline_rows", "rows_per_step"):
        with pytest.raises(ValueError, match=name):
            ModelServerConfig(**{name: 0})


@pytest.mark.timeout(120)
def test_an_evaluate_only_fit_neither_saves_nor_serves_and_a_fit_says_what_it_saved(
    ros, tmp_path: Path
) -> None:
    write_regrasp_campaign(tmp_path, "first", 80, seed=2)
    write_regrasp_campaign(tmp_path, "second", 120, seed=4)
    node = server(ros, tmp_path)
    fit, predict, _ = clients(ros)
    first = ros.call(fit, FitRegrasp.Request(campaigns=["first"]), timeout_s=90)
    assert first.success, first.message
    folder = Path(node.config.model_path)
    assert first.model_path == str(folder)
    assert sorted(first.saved_files) == sorted(str(f) for f in folder.iterdir())
    assert str(folder / "bundle.json") in first.saved_files
    assert f"saved in_hand, conditional to {folder} ({len(first.saved_files)} files)" in (
        first.message)
    assert math.isnan(first.holdout_log_loss)
    served = node.models
    stamp = (folder / "bundle.json").stat().st_mtime_ns
    before = ros.call(predict, predict_request(4)).p_grasped

    trial = ros.call(fit, FitRegrasp.Request(campaigns=["second"], holdout_fraction=0.25,
                                             evaluate_only=True), timeout_s=90)
    assert trial.success, trial.message
    assert trial.model_path == "" and list(trial.saved_files) == []
    assert "evaluate only: nothing saved, the served model is unchanged" in trial.message
    assert trial.trials_used == 90 and 0 < trial.holdout_log_loss < 2
    assert node.models is served and (folder / "bundle.json").stat().st_mtime_ns == stamp
    np.testing.assert_array_equal(ros.call(predict, predict_request(4)).p_grasped, before)
