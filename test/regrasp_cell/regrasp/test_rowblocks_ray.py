"""The CV objectives' row-block sums on Ray equal the in-process ones (issue 21).

Each objective is evaluated in process and on Ray, a local Ray of two CPUs and a two-node
cluster on this machine (ray.cluster_utils), on a pool of two actors; small N, so every
evaluation is a few calls of a few blocks each.  Both add the same per-block partial sums in
the same order, so the answers agree to far below the 1e-12 relative the issue allows (REL).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from regrasp_cell.regrasp.bandwidth import (
    DENSE,
    PAIRS,
    ConditionalLooLikelihood,
    ConditionalLSCV,
    LooLikelihood,
    LooPosteriorLogLoss,
    engine_for,
)
from regrasp_cell.regrasp.classifier import KDEBayesClassifier
from regrasp_cell.regrasp.conditional import ConditionalKDE
from regrasp_cell.regrasp.kernels import action_group, per_coordinate, state_group
from regrasp_cell.regrasp.rowblocks import RAY_MIN_PAIRS, InProcess, RayBlocks, executing
from regrasp_cell.regrasp.synthetic import make_regrasp_data

PAPER = (state_group(), action_group())
PER_COORD = per_coordinate(PAPER)
REL = 1e-12
H_FIT = np.array([1487.0, 1.9, 2.1, 2.6, 16.0, 737.0])
"""per-coordinate bandwidths of an in-hand fit (test_pairsum's)"""


@pytest.fixture(scope="module", params=["local", "two_nodes"])
def ray_blocks(request: pytest.FixtureRequest) -> Iterator[RayBlocks]:
    """A local Ray of 2 CPUs, or a head and a worker node of one CPU each; every objective on
    Ray (min_pairs=0), however small."""
    import ray

    cluster = None
    if request.param == "local":
        # address "local": a new Ray, never one another test left running on this machine
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
        address = "local"
    else:
        from ray.cluster_utils import Cluster

        cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, log_to_driver=False)
        address = cluster.address
    blocks = RayBlocks(address, min_pairs=0)
    try:
        yield blocks
    finally:
        blocks.close()
        ray.shutdown()
        if cluster is not None:
            cluster.shutdown()


def _data(n: int, seed: int = 3):
    d = make_regrasp_data(n, seed=seed)
    return d, np.hstack([d.s, d.a])


def _same(make, u: np.ndarray, ray_blocks: RayBlocks) -> None:
    """make(executor) -> objective; in process and on Ray: value, gradient, value alone."""
    _same_answers(make(InProcess()), make(ray_blocks), u, ray_blocks)


def _same_answers(local, remote, u: np.ndarray, ray_blocks: RayBlocks) -> None:
    """An objective in process and one whose sums run on ray_blocks give the same answers."""
    calls = ray_blocks.record.calls
    v0, g0 = local(u)
    v1, g1 = remote(u)
    assert v1 == pytest.approx(v0, rel=REL, abs=0.0)
    np.testing.assert_allclose(g1, g0, rtol=REL, atol=REL * np.max(np.abs(g0)))
    assert remote(u, False) == pytest.approx(local(u, False), rel=REL, abs=0.0)
    assert ray_blocks.record.calls - calls >= 2 * 2  # two evaluations, each split in calls


def test_the_ray_record_says_where(ray_blocks: RayBlocks) -> None:
    record = ray_blocks.record
    assert record.workers == 2
    assert record.nodes == (1 if record.where == "local" else 2)
    assert f"at {record.where} (2 workers" in record.describe()


@pytest.mark.parametrize("groups, h", [(PAPER, [2.5, 6.0]), (PER_COORD, H_FIT)])
def test_loo_likelihood_on_ray_equals_in_process(ray_blocks, groups, h) -> None:
    _, X = _data(300)
    _same(lambda ex: LooLikelihood(groups, X, engine=PAIRS, executor=ex),
          np.log(np.asarray(h, dtype=float)), ray_blocks)


def test_loo_likelihood_on_a_query_subset_on_ray_equals_in_process(ray_blocks) -> None:
    _, X = _data(400)
    _same(lambda ex: LooLikelihood(PAPER, X, query_rows=250, seed=5, executor=ex),
          np.log([2.5, 6.0]), ray_blocks)


@pytest.mark.parametrize("shared", [False, True])
def test_posterior_log_loss_on_ray_equals_in_process(ray_blocks, shared) -> None:
    d, X = _data(400)
    u = np.log(H_FIT if shared else np.concatenate([H_FIT, 1.3 * H_FIT]))
    _same(lambda ex: LooPosteriorLogLoss(PER_COORD, X, d.grasped, shared=shared, executor=ex),
          u, ray_blocks)


def test_conditional_likelihood_on_ray_equals_in_process(ray_blocks) -> None:
    d, X = _data(400)
    g = d.grasped
    _same(lambda ex: ConditionalLooLikelihood((state_group(),), PAPER, d.s_next[g], X[g],
                                              executor=ex),
          np.log([3.0, 4.0, 3.0]), ray_blocks)


def test_conditional_lscv_on_ray_equals_in_process(ray_blocks) -> None:
    d, X = _data(250)
    g = d.grasped
    _same(lambda ex: ConditionalLSCV((state_group(),), PAPER, d.s_next[g], X[g], block_rows=37,
                                     engine=PAIRS, executor=ex),
          np.log([3.0, 4.0, 3.0]), ray_blocks)


def test_a_seeded_fit_on_ray_gives_the_same_bandwidths(ray_blocks) -> None:
    """The classifier's posterior criterion on per-coordinate bandwidths, as the cell fits it;
    objectives built inside `executing` run on Ray."""
    d = make_regrasp_data(160, seed=11)

    def fit() -> KDEBayesClassifier:
        return KDEBayesClassifier(criterion="posterior", per_coordinate=True, seed=0).fit(
            d.s, d.a, d.grasped)

    local = fit()
    before = ray_blocks.record.on_ray
    with executing(ray_blocks):
        remote = fit()
    assert ray_blocks.record.on_ray - before >= 3  # both class likelihoods and the posterior
    # each evaluation agrees to 1e-12 (above); numpy's sums may round the last bit apart in
    # another process (a clean-clone run on two nodes: 1.2e-10 relative after 141 evaluations)
    np.testing.assert_allclose(remote.bandwidth_, local.bandwidth_, rtol=1e-8)


CONDITIONAL_BLOCK_ROWS = 37
"""LSCV row blocks of the conditional tests: a few per objective at small N, so that an
evaluation is split into calls on both actors."""


def test_the_engine_follows_where_the_objective_runs(ray_blocks) -> None:
    """engine_for: DENSE in process and below RayBlocks' min_pairs, PAIRS from it on."""
    cluster_default = RayBlocks(ray_blocks.address)  # RAY_MIN_PAIRS; no actor started
    assert engine_for(10**9, InProcess()) == DENSE
    assert engine_for(RAY_MIN_PAIRS - 1, cluster_default) == DENSE
    assert engine_for(RAY_MIN_PAIRS, cluster_default) == PAIRS
    assert engine_for(1, ray_blocks) == PAIRS


@pytest.mark.parametrize("method", ["ls", "ml"])
def test_the_conditional_objective_on_ray_equals_the_in_process_one(ray_blocks, method) -> None:
    """The objective ConditionalKDE builds under a Ray executor (the streamed engine, its
    blocks on the actors) against the one it builds in process (the dense engine)."""
    d, X = _data(250)
    g = d.grasped
    model = ConditionalKDE(method=method, block_rows=CONDITIONAL_BLOCK_ROWS)
    local = model.cv_objective(d.s_next[g], X[g])
    with executing(ray_blocks):
        remote = model.cv_objective(d.s_next[g], X[g])
    assert (local.engine, remote.engine) == (DENSE, PAIRS)
    _same_answers(local, remote, np.log([3.0, 4.0, 3.0]), ray_blocks)


def test_a_seeded_conditional_fit_on_ray_gives_the_same_bandwidths(ray_blocks) -> None:
    """III.C's LSCV fit with its warm start on a subsample, as the cell fits it: in process
    on the dense engine, under `executing` on the streamed one with its blocks on Ray."""
    d = make_regrasp_data(200, seed=11)
    g = d.grasped

    def fit() -> ConditionalKDE:
        return ConditionalKDE(warm_start_n=60, block_rows=CONDITIONAL_BLOCK_ROWS, seed=0).fit(
            d.s[g], d.a[g], d.s_next[g])

    local = fit()
    before = ray_blocks.record.on_ray
    with executing(ray_blocks):
        remote = fit()
    assert (local.cv_engine_, remote.cv_engine_) == (DENSE, PAIRS)
    assert ray_blocks.record.on_ray - before == 2  # the warm start's and the full search's
    # the engines agree to about 1e-15 per evaluation; the classifier's test allows 1e-8 on
    # the bandwidths of a fit for last-bit differences in another process
    np.testing.assert_allclose(remote.bandwidth_, local.bandwidth_, rtol=1e-8)
    assert remote.cv_score_ == pytest.approx(local.cv_score_, rel=1e-12, abs=0.0)
