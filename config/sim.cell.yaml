# The simulated cell hardware on its own: the world and its drivers, as real drivers would
# be started. The drivers are plugins of sim_world (they share its world in-process), so they
# are in sim_world's group: `cell sim --processes` keeps them in one process.
cell: sim
nodes:
  - executable: sim_world
    group: sim
  - executable: robot_driver
    group: sim
  - executable: gripper_driver
    group: sim
  - executable: depth_camera
    group: sim
  - executable: tactile_hand_driver
    group: sim
parameters: [sim.yaml]
