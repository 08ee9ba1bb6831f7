# The evidence cell's overrides (config/regrasp_evidence.cell.yaml, read after regrasp.yaml):
# the world gets the declared reality gap. One draw of the gap's fixed errors per campaign:
# set reality_gap_seed to the campaign's regrasp_runner.seed (both 0 here) and keep it for
# every shard and resume of that campaign.
sim_world:
  ros__parameters:
    reality_gap: reality_gap.yaml
    reality_gap_seed: 0

regrasp_runner:
  ros__parameters:
    campaign: regrasp_evidence
