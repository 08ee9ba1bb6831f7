"""Campaigns as shards under Ray (`cell CELL --shards N`).

Front door: `ShardedCampaign`. Layout of a sharded campaign folder and the trial ids of each
shard: `plan`; one shard on a Ray node: `shard`; the head's side: `intake`.
"""

from regrasp_cell.shards.campaign import ShardedCampaign

__all__ = ["ShardedCampaign"]
