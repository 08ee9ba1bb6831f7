# The haptic exploration protocol of paper 003 on the simulated hardware: the world with the
# tactile hand and the depth camera (one process group, as simulator plugins), the exploration
# server, the bag recorder and the protocol runner, which ends the cell when its campaign is
# done. `haptic_report <campaign>` then writes Tables 1-5 and Figs. 3 and 5
# (docs/haptic_protocol.md).
cell: haptic
nodes:
  - executable: sim_world
    group: sim
  - executable: depth_camera
    group: sim
  - executable: tactile_hand_driver
    group: sim
  - executable: haptic_explorer
  - executable: bag_recorder
  - executable: haptic_runner
    required: true
parameters: [sim.yaml, haptic.yaml, haptic_protocol.yaml]
