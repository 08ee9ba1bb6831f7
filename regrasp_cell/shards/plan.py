"""The plan of a sharded campaign, kept as `shards.json` in its folder.

A sharded campaign is a folder of shard campaigns (`<campaign>.shard_00/`, ...), one per cell
process; shard k runs the campaign's trial ids k, k + N, k + 2N, ... (`campaign.ShardSlice`), so
trial ids, and the seeds drawn from them (seed + trial id), are those of the same campaign run
unsharded. The plan records this, and a second start of the same campaign must agree with it.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from regrasp_cell.bagio.boundary import validate_campaign_name
from regrasp_cell.bagio.campaign import INDEX_FILE, SHARDS_FILE

PLAN_FORMAT = 1


def shard_folder_name(campaign: str, shard: int) -> str:
    """The folder, and campaign name, of one shard: "<campaign>.shard_07" (so a trial record
    names the campaign and the shard it was recorded in)."""
    return validate_campaign_name(f"{campaign}.shard_{shard:02d}")


@dataclass(frozen=True)
class ShardEntry:
    """One shard: its folder in the campaign folder and the trial ids it runs."""

    shard: int
    folder: str
    trial_ids: str  # for a reader: "k, k + N, k + 2N, ..."
    seeds: str  # for a reader: how its trials' seeds are drawn


@dataclass(frozen=True)
class ShardPlan:
    format: int
    cell: str
    campaign: str
    seed: int
    shard_count: int
    shards: tuple[ShardEntry, ...]

    @classmethod
    def new(cls, cell: str, campaign: str, seed: int, shard_count: int) -> ShardPlan:
        if shard_count < 1:
            raise ValueError(f"--shards must be >= 1, got {shard_count}")
        entries = tuple(
            ShardEntry(k, shard_folder_name(campaign, k), f"{k}, {k} + {shard_count}, "
                       f"{k} + 2*{shard_count}, ...", f"seed {seed} + trial id")
            for k in range(shard_count))
        return cls(PLAN_FORMAT, cell, campaign, seed, shard_count, entries)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str) -> ShardPlan:
        data = json.loads(text)
        data["shards"] = tuple(ShardEntry(**entry) for entry in data["shards"])
        return cls(**data)

    def check_same(self, other: ShardPlan) -> None:
        """ValueError naming the first field where a new start (`other`) differs."""
        for name in ("cell", "seed", "shard_count"):
            if getattr(self, name) != getattr(other, name):
                raise ValueError(
                    f"campaign {self.campaign} was started as {name} = {getattr(self, name)}, "
                    f"now {name} = {getattr(other, name)}: resume it with the same {name}, or "
                    "start a campaign under another name")


def settle_plan(folder: Path, plan: ShardPlan) -> ShardPlan:
    """The plan of the campaign in `folder`: `plan` written there for a new campaign, the one
    recorded there (checked against `plan`) for a resumed one. ValueError for an unsharded
    campaign of that name (its trials would be read twice)."""
    path = folder / SHARDS_FILE
    if path.exists():
        try:
            recorded = ShardPlan.from_json(path.read_text())
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise ValueError(f"{path}: unreadable shard plan ({error})") from error
        recorded.check_same(plan)
        return recorded
    if (folder / INDEX_FILE).exists():
        raise ValueError(f"campaign {plan.campaign} in {folder} was run without --shards: "
                         "resume it the same way, or start a sharded one under another name")
    folder.mkdir(parents=True, exist_ok=True)
    temporary = path.with_suffix(".json.tmp")
    with temporary.open("w") as handle:
        handle.write(plan.to_json())
        handle.flush()
        os.fsync(handle.fileno())
    temporary.rename(path)
    return plan
