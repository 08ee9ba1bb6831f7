# The regrasp cell of config/regrasp.cell.yaml in the world with the declared reality gap
# (config/reality_gap.yaml, docs/reality_gap.md): the evidence campaign's cell. Its parameter
# file regrasp_evidence.yaml is read last and turns the gap on.
cell: regrasp_evidence
nodes:
  - executable: sim_world
    group: sim
  - executable: robot_driver
    group: sim
  - executable: gripper_driver
    group: sim
  - executable: depth_camera
    group: sim
  - executable: pose_estimator
  - executable: bag_recorder
  - executable: regrasp_runner
    required: true
parameters: [sim.yaml, perception.yaml, regrasp.yaml, regrasp_evidence.yaml]
