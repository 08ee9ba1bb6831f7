# The regrasp trial runner against the scripted fake drivers (regrasp_cell.testing.fake_cell):
# no physics, no cameras; exercises the FSM, recovery, recording and resume in seconds.
# `cell regrasp_runner_fake --set regrasp_runner.trials=20 --set regrasp_runner.campaign=fake`
cell: regrasp_fake
nodes:
  - executable: regrasp_fake_cell
  - executable: bag_recorder
  - executable: regrasp_runner
    required: true
parameters: [regrasp.yaml]
