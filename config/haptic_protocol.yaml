# Parameters of the haptic protocol cell (config/haptic.cell.yaml, paper 003 sections 4.2, 5),
# on top of config/sim.yaml (hardware) and config/haptic.yaml (the exploration server).
# Every parameter is declared by its node with a description (docs/haptic_protocol.md).
# Units: m, rad, s, N; probe coordinates in m in the detected object's box frame.

sim_world:
  ros__parameters:
    scene: haptic_scene.yaml          # table with a high-friction top, one top-down camera
    steps_per_tick: 24
    # the tactile hand, parked out of the camera's view, top-down (x y z qx qy qz qw)
    tactile_hand_pose: [0.30, 0.45, 0.35, 1.0, 0.0, 0.0, 0.0]

tactile_hand_driver:
  ros__parameters:
    default_timeout_s: 15.0

haptic_explorer:
  ros__parameters:
    run_store_dir: bags/haptic_runs

haptic_runner:
  ros__parameters:
    use_sim_time: true
    cell: haptic
    campaign: haptic
    objects: [bottle, pipe_joint, printed_shape]
    methods: [grid, bo, ubo]
    runs: 5                           # per object and method (paper: 5)
    n_probes: 50                      # per run (paper: 50)
    n_lifts: 20                       # stability test per run (paper: 20)
    hold_s: 10.0                      # each lift held in the air (paper: 10 s)
    seed: 0
    place_objects: true               # simulated operator: /sim_world/spawn and remove
    randomize_world: true
    object_xy_m: [0.45, 0.0]
    object_name: haptic_object
    hand_orientation_xyzw: [1.0, 0.0, 0.0, 0.0]
    park_position_m: [0.30, 0.45, 0.35]
    workspace_min_m: [0.295, -0.20, -0.02]   # 31 x 40 cm, as the paper's workspace
    workspace_max_m: [0.605, 0.20, 0.40]
    plane_distance_m: 0.004
    cluster_eps_m: 0.03               # a bottle cap is seen 2.5 cm above its shoulder
    min_object_points: 100
    grip_size_m: 0.165                # thumb to middle fingertip, hand wide open
    hand_offset_m: [0.0, 0.0, 0.025]  # x_h, y_h, z_h of Algorithm 1 (z_h < the objects' half heights)
    min_palm_height_m: 0.155          # the open fingertips clear the table
    safe_height_m: 0.06
    along_fraction: 1.0
    across_half_m: 0.02               # the confined second coordinate (paper: < +-4 cm)
    ubo_input_sigma_m: 0.007          # UBO Sigma_x = sigma^2 I (placement uncertainty)
    probe_object_sigma_m: 0.002
    lift_object_sigma_m: 0.005
    object_yaw_sigma_rad: 0.05
    hand_sigma_m: 0.005
    contact_threshold_n: 0.3
    grasp_force_n: 5.0
    settle_s: 0.3
    lift_height_m: 0.10
    lift_settle_s: 0.5
    min_load_n: 0.3
    hold_fraction: 0.5
    speed_m_s: 0.15
    hand_timeout_s: 15.0
    open_timeout_s: 1.5               # a finger wedged on the object does not stop the protocol
    service_timeout_s: 20.0
    state_timeout_s: 2.0
    recorder_timeout_s: 30.0          # wall s
    leftover_timeout_s: 5.0           # sim s: at start, for the drivers to end a killed runner's commands
    max_consecutive_failures: 5
    max_consecutive_faults: 2         # runs ended by a fault of the cell (clock stopped, driver gone)
    clock_stall_s: 3.0                # wall s a wait may see the clock stand still or its server gone
    command_retries: 1                # a command answered done without effect is sent again this often, then a fault
    shards: 1                     # set by `cell --shards N`: this runner runs every N-th trial id
    shard: 0                      # ... from this one on
    status_period_s: 1.0
    show_progress: true
    exit_when_done: true

bag_recorder:
  ros__parameters:
    bag_root: bags
    trial_event_topic: /trial_events
    topics:
      - /haptic/probes:regrasp_cell_interfaces/msg/HapticProbe
      - /haptic/lifts:regrasp_cell_interfaces/msg/HapticLift
      - /haptic/runs:regrasp_cell_interfaces/msg/HapticRunResult
      - /haptic/status:regrasp_cell_interfaces/msg/CellStatus
      - /sim/world_info:regrasp_cell_interfaces/msg/WorldInfo
      - /sim/ground_truth:regrasp_cell_interfaces/msg/ObjectPoses
      - /tactile/state:regrasp_cell_interfaces/msg/TactileState
      - /cameras/fused/points:sensor_msgs/msg/PointCloud2
    close_delay_s: 0.5
    discovery_period_s: 0.5
    max_buffered_messages: 50000
