# The regrasp cell of paper 000 on the simulated hardware: the world and its drivers (one
# process group, as simulator plugins), the pose estimator, the bag recorder and the trial
# runner, which ends the cell when its campaign is done. `make demo` runs this cell, then
# fits the models and writes the validation report (`regrasp_report`).
cell: regrasp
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
parameters: [sim.yaml, perception.yaml, regrasp.yaml]
