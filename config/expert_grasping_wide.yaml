# The expert-grasping evaluation with the wide parallel gripper (regrasp_cell.sim.hands:
# panda_wide, 140 mm stroke: the Panda fingers on the stock hand body with 70 mm travel each).
# Loaded after expert_grasping.yaml by config/expert_grasping_wide.cell.yaml; only the hand,
# the planner's jaw opening, the tree trained with that hand and the campaign name change.

sim_world:
  ros__parameters:
    scene: |
      hand: panda_wide
      platform: null
      cubes: {count: 0}
      cameras:
        - {name: cam0, eye: [1.0, 0.40, 0.60], target: [0.5, 0.0, 0.05]}
        - {name: cam1, eye: [0.15, -0.50, 0.65], target: [0.5, 0.0, 0.05]}

box_grasp_planner:
  ros__parameters:
    gripper_opening_m: 0.14
    expert_tree_path: bags/models/expert_wide/expert_tree.npz   # expert_demonstrate --hand panda_wide
box_grasp_planner_centered:     # renamed nodes read only their own section (expert_grasping.yaml)
  ros__parameters:
    gripper_opening_m: 0.14
box_grasp_planner_geometric:
  ros__parameters:
    gripper_opening_m: 0.14

expert_grasp_runner:
  ros__parameters:
    campaign: expert_grasping_wide
    open_width_m: 0.14
