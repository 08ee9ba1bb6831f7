"""Row-block execution of the CV objectives without Ray: the fixed order of addition and the
checks of a Ray address (issue 21; test_rowblocks_ray runs them on Ray)."""

from __future__ import annotations

import re
import socket

import numpy as np
import pytest

from regrasp_cell.regrasp.bandwidth import LooLikelihood, _LooRows
from regrasp_cell.regrasp.kernels import action_group, state_group
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.pairsum import PARALLEL_MIN_PAIRS, PairSums
from regrasp_cell.regrasp.report_cli import main as report_main
from regrasp_cell.regrasp.rowblocks import (
    InProcess,
    add_blocks,
    block_sums,
    check_ray_address,
    current_executor,
    executing,
    fit_on,
)
from regrasp_cell.regrasp.synthetic import make_regrasp_data
from regrasp_cell.shards.campaign import LOCAL_RAY_SYSTEM_CONFIG

from .regrasp_bags import write_regrasp_campaign

PAPER = (state_group(), action_group())


@pytest.mark.parametrize("address", ["", "local", "auto", "10.0.0.5:6379", "head-1:6379",
                                     "ray://head.example:10001"])
def test_ray_addresses_the_campaigns_take_are_accepted(address: str) -> None:
    assert check_ray_address(address) == address


@pytest.mark.parametrize("address", ["localhost", "10.0.0.5:", "head:0", "head:70000",
                                     "http://head:6379", "head:6379/x", " local"])
def test_malformed_ray_addresses_are_refused_by_name(address: str) -> None:
    with pytest.raises(ValueError, match=r"^ray_address: expected .* got"):
        check_ray_address(address)
    with pytest.raises(ValueError, match=r"^--ray-address: "), fit_on(
            address, field_name="--ray-address"):
        pass


def test_an_address_where_nothing_listens_is_refused_by_name() -> None:
    with socket.socket() as sock:  # a port of this machine that was free a moment ago
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with pytest.raises(ValueError, match=rf"^ray_address: no Ray cluster answers at "
                                         rf"'127.0.0.1:{port}'"), fit_on(f"127.0.0.1:{port}"):
        pass


def test_blocks_are_summed_per_block_then_added_in_order() -> None:
    rng = np.random.default_rng(0)
    terms = rng.normal(size=(150, 3)) * 10.0 ** rng.integers(-8, 8, size=(150, 1))
    parts = block_sums(terms, 64)
    assert parts.shape == (3, 3)
    np.testing.assert_allclose(parts[2], terms[128:].sum(axis=0), rtol=1e-14)
    # the same numbers whatever else is summed beside them (a task's range of blocks)
    np.testing.assert_array_equal(block_sums(terms[64:], 64), parts[1:])
    total = add_blocks(parts)
    np.testing.assert_array_equal(total, (parts[0] + parts[1]) + parts[2])
    np.testing.assert_allclose(total, terms.sum(axis=0), rtol=1e-12)
    # one column per row when there is only the value
    assert block_sums(terms[:, 0], 64).shape == (3, 1)


def test_in_process_evaluation_does_not_depend_on_how_rows_are_split() -> None:
    """What a Ray task computes (a range of whole blocks, one thread) is what the in-process
    call computes for those blocks: the blocks of any split are the same numbers."""
    d = make_regrasp_data(300, seed=2)
    X = np.hstack([d.s, d.a])
    rows = _LooRows(PairSums(PAPER, X, X, exclude=np.arange(300)))
    h = np.array([2.5, 6.0])
    whole = rows.terms(h, 0, 300, True, False)
    split = np.vstack([rows.terms(h, 0, 128, True, True), rows.terms(h, 128, 300, True, True)])
    np.testing.assert_array_equal(split, whole)


def test_one_thread_and_numba_threads_give_the_same_rows() -> None:
    """A Ray call sums on one thread, a large in-process sum on numba's threads (above
    PARALLEL_MIN_PAIRS): every row is the same number either way."""
    d = make_regrasp_data(2100, seed=4)
    X = np.hstack([d.s, d.a])
    pairs = PairSums(PAPER, X, X, exclude=np.arange(2100))
    assert pairs.n_pairs >= PARALLEL_MIN_PAIRS
    h = np.array([2.5, 6.0])
    for a, b in zip(pairs.log_sums(h), pairs.log_sums(h, serial=True), strict=True):
        np.testing.assert_array_equal(a, b)


def test_objectives_take_the_executor_of_their_context() -> None:
    assert isinstance(current_executor(), InProcess)
    d = make_regrasp_data(40, seed=2)
    X = np.hstack([d.s, d.a])
    with fit_on("") as executor:
        assert current_executor() is executor
        LooLikelihood(PAPER, X)
        with executing(InProcess()) as inner:
            assert current_executor() is inner
        assert current_executor() is executor
    assert executor.record.in_process == 1
    assert executor.record.describe() == "in process (1 objectives)"
    assert current_executor() is not executor


def test_regrasp_report_refuses_a_malformed_ray_address(tmp_path, capsys) -> None:
    assert report_main(["demo", "--bag-root", str(tmp_path), "--ray-address", "nowhere"]) == 2
    assert "error: --ray-address: expected" in capsys.readouterr().err


def test_the_model_server_refuses_a_malformed_ray_address() -> None:
    from regrasp_cell.nodes.regrasp_model_server import ModelServerConfig

    assert ModelServerConfig().ray_address == ""
    with pytest.raises(ValueError, match=r"^ray_address: expected"):
        ModelServerConfig(ray_address="head")


def test_regrasp_report_on_a_local_ray_saves_the_models_of_the_in_process_fit(
        tmp_path, capsys) -> None:
    """The command's whole path: a Ray started for the report and stopped after it, the
    bundle of the same fit in process, and the report says where the fits ran.  (At this
    size every objective is below RAY_MIN_PAIRS and stays in process; test_rowblocks_ray
    sends objectives and a seeded fit to Ray.)"""
    import ray

    write_regrasp_campaign(tmp_path, "r", 120, seed=3, n_platform=30)
    assert report_main(["r", "--bag-root", str(tmp_path), "--save-model", str(tmp_path / "m"),
                        "--ray-address", "local"]) == 0
    assert re.search(r"fits ran on Ray at local \(\d+ workers on 1 node\(s\)\)",
                     capsys.readouterr().out)
    assert not ray.is_initialized()
    # ray.init adds its session's settings to the _system_config it is given: the campaigns'
    # constant must come out as it went in, for the process's next local Ray
    assert LOCAL_RAY_SYSTEM_CONFIG == {"worker_niceness": 0}
    # the same command in process: the same variants chosen on the training trials, the same fit
    assert report_main(["r", "--bag-root", str(tmp_path), "--save-model",
                        str(tmp_path / "m_local")]) == 0
    local = RegraspModels.load(tmp_path / "m_local").summary
    on_ray = RegraspModels.load(tmp_path / "m").summary
    assert on_ray.classifier_bandwidths_mm == local.classifier_bandwidths_mm
    assert on_ray.conditional_bandwidths_mm == local.conditional_bandwidths_mm
    assert on_ray.cv_scores == local.cv_scores
