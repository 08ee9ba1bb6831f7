"""`cell regrasp --shards 2` on a two-node Ray cluster on this machine: one shard per node,
every bag sent to the head's folder, a shard's Ray worker killed in the middle of a trial and
run again by Ray, and the campaign verified trial by trial."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from regrasp_cell.bagio import read_campaign
from regrasp_cell.bagio.campaign import read_index
from regrasp_cell.regrasp.dataset import TRIALS_TOPIC
from regrasp_cell.shards.shard import STAGING_ENV

REPO = Path(__file__).resolve().parents[3]
TRIALS = 4
KILL_DEADLINE_S = 200
SHARD_0, SHARD_1 = "sharded.shard_00", "sharded.shard_01"


def _open_trial(folder: Path) -> str | None:
    """The trial bag being written in `folder` (a trial folder not in the index yet)."""
    if not folder.is_dir():
        return None
    indexed = {r.bag for r in read_index(folder)[0].values()}
    return next((p.name for p in folder.iterdir()
                 if p.name.startswith("trial_") and p.name not in indexed), None)


@pytest.mark.campaign
@pytest.mark.timeout(420)
def test_a_sharded_campaign_on_two_nodes_survives_a_killed_worker(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from ray.cluster_utils import Cluster

    staging = tmp_path / "staging"
    monkeypatch.setenv(STAGING_ENV, str(staging))  # the raylets and their workers inherit it
    monkeypatch.setenv("PYTHONPATH", str(REPO))
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        command = [str(Path(sys.executable).parent / "cell"), "regrasp", "--shards", "2",
                   "--ray-address", cluster.address]
        for key, value in {"regrasp_runner.campaign": "sharded",
                           "regrasp_runner.trials": TRIALS,
                           "bag_recorder.bag_root": tmp_path / "bags"}.items():
            command += ["--set", f"{key}={value}"]
        with subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True) as campaign:
            # the Ray worker of shard 1, once its cell is in the middle of its first trial
            deadline = time.monotonic() + KILL_DEADLINE_S
            victim, cut = None, None
            while victim is None and time.monotonic() < deadline and campaign.poll() is None:
                for log in staging.glob(f"*/sharded/logs/{SHARD_1}.log"):
                    cut = _open_trial(log.parent.parent / SHARD_1)
                    if cut is not None:
                        victim = int(re.findall(r"shard process (\d+)", log.read_text())[-1])
                time.sleep(0.05)
            assert victim is not None, "shard 1 never started a trial"
            os.kill(victim, signal.SIGKILL)
            stderr = campaign.communicate(timeout=KILL_DEADLINE_S)[1]
        assert campaign.returncode == 0, stderr[-3000:]
    finally:
        cluster.shutdown()
    first_nodes = {log.parts[-4] for log in staging.glob("*/sharded/logs/*.log")
                   if "--- start 1 " in log.read_text()}
    assert len(first_nodes) == 2  # one shard per node (one CPU each)
    read = read_campaign(tmp_path / "bags" / "sharded", topics=[TRIALS_TOPIC])
    assert read.skipped == []
    assert [t.trial_id for t in read.trials] == list(range(TRIALS))  # none lost, none twice
    assert [t.bag.parent.name for t in read.trials] == [SHARD_0, SHARD_1] * (TRIALS // 2)
    for trial in read.trials:
        record = trial.first(TRIALS_TOPIC)
        assert record.trial_id == trial.trial_id and record.seed == trial.seed == trial.trial_id
        assert record.campaign == trial.bag.parent.name
    assert not list((tmp_path / "bags").glob("sharded/*/_incomplete"))  # head: whole bags only
    # the trial the kill cut short was run again from its start: its unfinished bag stayed on
    # the node (moved aside when the shard restarted there), and the head has its whole bag once
    cut_copies = [*staging.glob(f"*/sharded/{SHARD_1}/_incomplete/{cut}.*"),
                  *staging.glob(f"*/sharded/{SHARD_1}/{cut}")]
    assert any(not (p / "metadata.yaml").exists()
               or "outcome" not in (p / "metadata.yaml").read_text() for p in cut_copies)
