"""A sharded campaign without Ray: its plan, the head's intake of bags recorded elsewhere, a shard
resuming on another node, and readers that see it as the unsharded campaign."""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path

import pytest

from regrasp_cell.bagio import CampaignRecorder, read_campaign
from regrasp_cell.bagio.campaign import INCOMING_DIR, campaign_index, read_index
from regrasp_cell.bagio.errors import BagWriteError
from regrasp_cell.regrasp import report_cli
from regrasp_cell.shards.intake import ShardState, TrialIntake
from regrasp_cell.shards.plan import ShardPlan, settle_plan
from regrasp_cell.shards.shard import ShardJob, forward, sync_down
from test.regrasp_cell.regrasp.regrasp_bags import write_regrasp_campaign


def sharded_copy(root: Path, flat: str, name: str, shards: int) -> TrialIntake:
    """The trials of campaign `flat` sent shard by shard (trial id mod shards) to an intake."""
    plan = settle_plan(root / name, ShardPlan.new("regrasp", name, 0, shards))
    intake = TrialIntake(root / name, plan)
    index, _ = read_index(root / flat)
    for trial_id, record in index.items():
        files = {f.name: f.read_bytes() for f in (root / flat / record.bag).iterdir()}
        assert intake.put(trial_id % shards, asdict(record), files)
    return intake


def test_a_plan_is_kept_and_a_different_start_refused_by_name(tmp_path: Path) -> None:
    plan = settle_plan(tmp_path / "c", ShardPlan.new("regrasp", "c", 7, 3))
    assert [e.folder for e in plan.shards] == ["c.shard_00", "c.shard_01", "c.shard_02"]
    assert settle_plan(tmp_path / "c", ShardPlan.new("regrasp", "c", 7, 3)) == plan
    with pytest.raises(ValueError, match="shard_count = 3, now shard_count = 2"):
        settle_plan(tmp_path / "c", ShardPlan.new("regrasp", "c", 7, 2))
    with pytest.raises(ValueError, match="seed = 7, now seed = 8"):
        settle_plan(tmp_path / "c", ShardPlan.new("regrasp", "c", 8, 3))
    CampaignRecorder(tmp_path, "flat").close()
    (tmp_path / "flat" / "index.jsonl").write_text("")
    with pytest.raises(ValueError, match="was run without --shards"):
        settle_plan(tmp_path / "flat", ShardPlan.new("regrasp", "flat", 0, 2))
    with pytest.raises(BagWriteError, match="was run as shards"):
        CampaignRecorder(tmp_path, "c")


def test_a_sharded_campaign_reads_and_reports_as_the_unsharded_one(tmp_path: Path) -> None:
    write_regrasp_campaign(tmp_path, "flat", 50, seed=5, n_platform=25)
    sharded_copy(tmp_path, "flat", "sharded", 3)
    flat, sharded = read_campaign(tmp_path / "flat"), read_campaign(tmp_path / "sharded")
    assert sharded.skipped == [] and len(sharded.trials) == 75
    assert [(t.trial_id, t.outcome, t.seed) for t in sharded.trials] == [
        (t.trial_id, t.outcome, t.seed) for t in flat.trials]
    assert all(a.messages["/regrasp/trials"][0].msg.s.tolist()
               == b.messages["/regrasp/trials"][0].msg.s.tolist()
               for a, b in zip(flat.trials, sharded.trials, strict=True))
    assert {t.bag.parent.name for t in sharded.trials} == {
        f"sharded.shard_{k:02d}" for k in range(3)}
    summaries = []
    for name in ("flat", "sharded"):
        assert report_cli.main([name, "--bag-root", str(tmp_path),
                                "--out", str(tmp_path / f"report_{name}")]) == 0
        summaries.append(json.loads((tmp_path / f"report_{name}" / "summary.json").read_text()))
    assert summaries[0] == summaries[1]


def test_a_resent_bag_is_not_written_twice_and_a_cut_import_is_redone(tmp_path: Path) -> None:
    write_regrasp_campaign(tmp_path, "flat", 4, seed=1)
    intake = sharded_copy(tmp_path, "flat", "sharded", 2)
    record = intake.indexed(0)[0]
    files = {f.name: f.read_bytes() for f in (tmp_path / "flat" / record["bag"]).iterdir()}
    assert not intake.put(0, record, files)
    lines = (tmp_path / "sharded" / "sharded.shard_00" / "index.jsonl").read_text().splitlines()
    assert len(lines) == 2
    # an import cut short before its rename leaves only the staging copy: the trial is not
    # indexed, and sending it again completes it
    shard = tmp_path / "sharded" / "sharded.shard_01"
    (shard / INCOMING_DIR / "trial_000009").mkdir(parents=True)
    (shard / INCOMING_DIR / "trial_000009" / "part.mcap").write_bytes(b"cut")
    again = TrialIntake(tmp_path / "sharded", intake.plan)
    assert 9 not in {r["trial_id"] for r in again.indexed(1)}
    assert again.put(1, {**record, "trial_id": 9, "bag": "trial_000009"}, files)
    assert sorted(campaign_index(tmp_path / "sharded")[0]) == [0, 1, 2, 3, 9]


class DirectIntake:
    """The head's TrialIntake reached without Ray."""

    def __init__(self, intake: TrialIntake) -> None:
        self.intake, self.sent = intake, 0

    def indexed(self, shard: int) -> list[dict]:
        return self.intake.indexed(shard)

    def put(self, shard: int, record: dict, files: dict[str, bytes]) -> bool:
        self.sent += 1
        return self.intake.put(shard, record, files)

    def started(self, shard: int, node_id: str) -> None:
        self.intake.started(shard, node_id)

    def ended(self, shard: int, state: ShardState, detail: str = "") -> None:
        self.intake.ended(shard, state, detail)


def test_a_shard_sends_each_finished_trial_once_and_resumes_on_another_node(
        tmp_path: Path) -> None:
    plan = settle_plan(tmp_path / "head" / "c", ShardPlan.new("regrasp", "c", 0, 2))
    intake = DirectIntake(TrialIntake(tmp_path / "head" / "c", plan))
    node_a = tmp_path / "node_a" / "c"
    write_regrasp_campaign(node_a, "c.shard_01", 3, seed=2)  # ids 0-2 stand in for 1, 3, 5
    held: set[int] = set()
    assert forward(node_a / "c.shard_01", 1, held, intake) == 3
    assert forward(node_a / "c.shard_01", 1, held, intake) == 0 and intake.sent == 3
    # the shard moves to node b: it starts from the head's index, without the bags
    node_b = tmp_path / "node_b" / "c" / "c.shard_01"
    assert sync_down(node_b, intake.indexed(1)) == 3
    assert sorted(read_index(node_b)[0]) == [0, 1, 2]
    assert sync_down(node_b, intake.indexed(1)) == 0
    held_b = {r["trial_id"] for r in intake.indexed(1)}
    assert forward(node_b, 1, held_b, intake) == 0  # nothing new, nothing resent
    shutil.rmtree(node_a)
    assert len(read_campaign(tmp_path / "head" / "c").trials) == 3


def test_a_shard_cell_runs_its_own_trial_ids_into_its_own_folder() -> None:
    job = ShardJob("/cells/regrasp.cell.yaml", ("regrasp_runner.trials=8",
                   "regrasp_runner.campaign=mine", "bag_recorder.bag_root=/bags"),
                   "regrasp_runner", "bag_recorder", "mine", 1, 2, "/bags/mine", shared=False)
    command = job.cell_command(Path("/tmp/stage/node/mine"))
    sets = [command[i + 1] for i, part in enumerate(command) if part == "--set"]
    assert sets == ["regrasp_runner.trials=8", "regrasp_runner.campaign=mine.shard_01",
                    "regrasp_runner.shard=1", "regrasp_runner.shards=2",
                    "regrasp_runner.show_progress=false",
                    "bag_recorder.bag_root=/tmp/stage/node/mine"]
    assert ShardJob(*job.__dict__.values()).bag_root("node") != Path("/bags/mine")
    shared = ShardJob(**{**job.__dict__, "shared": True})
    assert shared.bag_root("node") == Path("/bags/mine")


def test_the_shards_get_the_users_settings_as_typed(tmp_path: Path) -> None:
    from regrasp_cell.ros.cell import find_cell_file, load_cell
    from regrasp_cell.shards import ShardedCampaign

    sets = ["regrasp_runner.campaign=big", "sim_world.world_name=lab cell",
            f"bag_recorder.bag_root={tmp_path}"]
    sharded = ShardedCampaign.prepare(load_cell(find_cell_file("regrasp")), sets, "2", None)
    assert sharded.sets == sets  # not the checked form ("'lab cell'"), which a cell re-quotes
    assert (sharded.campaign, sharded.head_folder) == ("big", tmp_path / "big")
    assert sharded.runner == "regrasp_runner" and sharded.recorder == "bag_recorder"
    with pytest.raises(ValueError, match="'clock_stall_s'"):
        ShardedCampaign.prepare(load_cell(find_cell_file("regrasp")),
                                ["regrasp_runner.clock_stall_s=0.0"], "2", None)


def test_a_local_ray_runs_the_shards_at_the_users_priority(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ray's default worker niceness (15) would run a local campaign's cells below every other
    process of the machine; a cluster given by address keeps its own setting."""
    import ray

    from regrasp_cell.ros.cell import find_cell_file, load_cell
    from regrasp_cell.shards.campaign import LOCAL_RAY_SYSTEM_CONFIG, ShardedCampaign

    class StartedError(Exception):
        pass

    asked: dict = {}

    def init(**options) -> None:
        asked.update(options)
        raise StartedError

    monkeypatch.setattr(ray, "init", init)
    spec = load_cell(find_cell_file("regrasp"))
    for address, system_config in ((None, LOCAL_RAY_SYSTEM_CONFIG), ("10.0.0.9:6379", None)):
        asked.clear()
        campaign = ShardedCampaign.prepare(spec, [f"bag_recorder.bag_root={tmp_path}"], "2",
                                           address)
        with pytest.raises(StartedError):
            campaign.run()
        assert asked["address"] == address and asked.get("_system_config") == system_config
    assert LOCAL_RAY_SYSTEM_CONFIG == {"worker_niceness": 0}
