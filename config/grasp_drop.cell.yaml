# The grasp-and-drop cell of paper 001 (section 5) on the simulated hardware: the world and its
# drivers (one process group, as simulator plugins), the pose estimator, the grasp density
# server, the box planner (demonstration-based initial densities), the bag recorder and the
# trial runner, which ends the cell when its campaign is done. docs/grasp_drop.md.
cell: grasp_drop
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
  - executable: grasp_density_server
  - executable: box_grasp_planner
  - executable: bag_recorder
  - executable: grasp_drop_runner
    required: true
parameters: [sim.yaml, perception.yaml, grasp_density.yaml, box_planner.yaml, grasp_drop.yaml]
