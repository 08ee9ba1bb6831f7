# The expert-grasping evaluation of paper 002 (Sec. IV) on the simulated hardware: the world and
# its drivers (one process group), the box-decomposition planner with the expert tree, the bag
# recorder and the trial runner, which ends the cell when its campaign is done.
# Needs bags/models/expert/expert_tree.npz (expert_demonstrate); see docs/expert_grasping.md.
cell: expert_grasping
nodes:
  - executable: sim_world
    group: sim
  - executable: robot_driver
    group: sim
  - executable: gripper_driver
    group: sim
  - executable: depth_camera
    group: sim
  - executable: box_grasp_planner
  - executable: box_grasp_planner
    name: box_grasp_planner_centered
  - executable: box_grasp_planner
    name: box_grasp_planner_geometric
  - executable: bag_recorder
  - executable: expert_grasp_runner
    required: true
parameters: [sim.yaml, box_planner.yaml, expert_grasping.yaml]
