# The closed-loop regrasp_goal cell (issue 24) on the simulated hardware: the regrasp cell's
# world, drivers, estimator and recorder, the regrasp planner (on the model server's saved
# model, config/regrasp_planner.yaml) and the goal runner, which ends the cell when its episodes
# are done. `cell regrasp_goal --set regrasp_goal_runner.planner=geometric` for another variant.
cell: regrasp_goal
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
  - executable: regrasp_planner
  - executable: regrasp_goal_runner
    required: true
parameters: [sim.yaml, perception.yaml, regrasp_planner.yaml, regrasp_goal.yaml]
