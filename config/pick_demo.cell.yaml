# Demo: the simulated cell picks up the first queue cube once and records the run to a bag
# (bags/pick_demo/). `cell pick_demo` ends when pick_demo has seen its trial indexed.
cell: pick_demo
nodes:
  - executable: sim_world
    group: sim
  - executable: robot_driver
    group: sim
  - executable: gripper_driver
    group: sim
  - executable: depth_camera
    group: sim
  - executable: bag_recorder
  - executable: pick_demo
    required: true
parameters: [sim.yaml]
