"""Tables 1-5 and the figures on hand-made run records."""

import copy

import numpy as np
import pytest

from haptic_explore.report import (
    ProbeRecord,
    RunRecord,
    frequency_table,
    table1,
    table2,
    write_report,
)


def _run(trial, obj, method, run, best_world, best_x, observed, outcomes, n_probes=4):
    probes = [ProbeRecord(k, np.array([0.01 * k, 0.0]),
                          np.array([best_world[0] + 0.01 * k, best_world[1]]), float(k),
                          np.array([0.01 * min(k, 2), 0.0])) for k in range(n_probes)]
    return RunRecord(trial, obj, method, run, np.array(best_x), np.array(best_world),
                     observed, list(outcomes), probes)


@pytest.fixture
def runs():
    return [
        _run(0, "bottle", "grid", 0, (0.40, 0.10), (0.01, 0.0), 20.0, [0] * 4),
        _run(1, "bottle", "grid", 1, (0.42, 0.12), (0.03, 0.0), 30.0, [0, 0, 1, 2]),
        _run(2, "bottle", "ubo", 0, (0.45, 0.00), (0.00, 0.0), 25.0, [0, 0, 0, 1]),
        _run(3, "bottle", "ubo", 1, (0.45, 0.00), (0.00, 0.0), 25.0, [0, 0, 0, 0]),
        _run(4, "pipe_joint", "grid", 0, (0.50, 0.0), (0.0, 0.0), 1.0, [2, 2, 2, 2]),
        RunRecord(5, "pipe_joint", "ubo", 0, np.full(2, np.nan), np.full(2, np.nan), 0.0, [],
                  outcome="detection_failed"),
    ]


def _row(table: str, label: str) -> list[str]:
    line = next(x for x in table.splitlines() if x.startswith(f"| {label} |"))
    return [c.strip() for c in line.strip("|").split("|")[1:]]


def test_table1_means_and_spreads(runs):
    t = table1(runs)
    assert t.splitlines()[0].split("|")[2:5] == [" bottle UNI ", " bottle UBO ", " pipe_joint UNI "]
    assert _row(t, "mu X-cord (cm)")[:3] == ["41.00", "45.00", "50.00"]
    # sample std of 40 and 42 cm
    assert _row(t, "sigma X-cord (cm)")[:3] == [f"{np.std([40, 42], ddof=1):.2f}", "0.00", "0.00"]
    assert _row(t, "mu Y-cord (cm)")[0] == "11.00"
    assert _row(t, "mu along (cm)")[0] == "2.00"
    assert _row(t, "mu grasp metric (N^3)")[:2] == ["25.00", "25.00"]
    assert _row(t, "sigma grasp metric (N^3)")[0] == f"{np.std([20, 30], ddof=1):.2f}"
    # the failed pipe joint UBO run has no best grasp
    assert _row(t, "mu X-cord (cm)")[3] == "-"


def test_table2_states_success_and_score(runs):
    t = table2(runs)
    # bottle grid: 6 stable, 1 partial, 1 failure of 8 lifts
    assert _row(t, "Total stable (%)")[0] == "75.0"
    assert _row(t, "Total partial (%)")[0] == "12.5"
    assert _row(t, "Total failure (%)")[0] == "12.5"
    assert _row(t, "Success rate (%)")[0] == "87.5"
    assert _row(t, "Stability score")[0] == f"{(60 + 5) / 80 * 100:.1f}"
    # bottle ubo: 7 stable, 1 partial -> score 93.75
    assert _row(t, "Stability score")[1] == "93.8"
    assert _row(t, "Success rate (%)")[2] == "0.0"
    assert _row(t, "Lifts") == ["8", "8", "4", "0"]


def test_frequency_tables_per_experiment(runs):
    t = frequency_table(runs, "bottle")
    assert t.splitlines()[0] == ("| | UNI Stable | UNI Partial | UNI Fail | UBO Stable | "
                                 "UBO Partial | UBO Fail |")
    assert _row(t, "Exp 1") == ["4", "0", "0", "3", "1", "0"]
    assert _row(t, "Exp 2") == ["2", "1", "1", "4", "0", "0"]
    p = frequency_table(runs, "pipe_joint")
    assert _row(p, "Exp 1") == ["0", "0", "4", "-", "-", "-"]


def test_write_report_writes_markdown_and_figures(runs, tmp_path):
    path = write_report(runs, tmp_path, title="hand-made", notes=["a note"])
    text = path.read_text()
    assert "6 runs (5 completed), 20 probes, 20 lifts." in text
    assert "## Table 3: stability per experiment, bottle" in text
    assert "## Table 4: stability per experiment, pipe_joint" in text
    assert "trial 5: pipe_joint ubo run 0: detection_failed" in text
    assert "- a note" in text
    for png in ("fig3_explored_points.png", "fig5_convergence_stability.png"):
        data = (tmp_path / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_shards_are_pooled_and_overlapping_ones_refused(runs, monkeypatch, tmp_path):
    from haptic_explore import report_cli

    shards = {"bottle_shard": runs[:4], "pipe_shard": runs[4:], "again": runs[:1]}
    monkeypatch.setattr(report_cli, "runs_from_campaign",
                        lambda folder: (shards[folder.name], [f"note of {folder.name}"]))
    pooled, notes = report_cli.pooled_runs([tmp_path / "bottle_shard", tmp_path / "pipe_shard"])
    assert pooled == runs[:4] + runs[4:]
    assert notes == ["bottle_shard: note of bottle_shard", "pipe_shard: note of pipe_shard"]
    with pytest.raises(ValueError, match="bottle_shard and again both hold run 0 of grid"):
        report_cli.pooled_runs([tmp_path / "bottle_shard", tmp_path / "again"])
    # records equal in content (a bag copied) are still told apart
    out = write_report([*runs, copy.deepcopy(runs[0])], tmp_path / "report")
    assert "7 runs (6 completed)" in out.read_text()
