# Parameters of the regrasp cell's trial runner (paper 000) and of its bag recorder.
# Use with the simulated hardware (config/sim.yaml) or config/regrasp_runner_fake.cell.yaml.
# Every parameter is declared by its node with a description (docs/regrasp_runner.md).
# Units: the paper's quantities in mm and rad; timeouts in the node clock's seconds
# (simulated seconds under use_sim_time).

regrasp_runner:
  ros__parameters:
    use_sim_time: true
    cell: regrasp
    campaign: regrasp
    trials: 300
    seed: 0
    scene: ""                     # same value as sim_world's: the cell's static calibration
    object: cube
    randomize_world: true         # simulated cell: /sim_world/randomize with each trial's seed
    # a = (d, z, alpha) relative to the platform edge, sampled uniformly over these ranges
    action_d_mm: [0.0, 60.0]
    action_z_mm: [15.0, 60.0]
    action_alpha_rad: [0.0, 1.5707963267948966]
    # the place of Fig. 1: hand centre 30 mm from the edge (the geometric model's c), at a fixed
    # height of 60 mm above the platform, state-y axis horizontal (alpha = pi/2)
    place_d_mm: 30.0
    place_height_mm: 60.0
    place_alpha_rad: 1.5707963267948966
    place_along_edge_mm: 0.0
    platform_pick_d_spread_mm: 30.0
    approach_mm: 60.0
    lift_mm: 80.0
    speed_m_s: 0.0                # 0 = the arm driver's default
    # moves that hold the cube turn the hand at 2 rad/s (driver default 1): a held cube moved
    # as much in the hand at 1, 2 and 3 rad/s (1.0 / 1.0 / 0.9 mm, 4.1 / 3.8 / 3.5 deg, none
    # dropped, 18 grasps each; docs/regrasp_runner.md)
    angular_speed_rad_s: 2.0
    # a cube picked from the queue is carried to the in-hand view at 0.4 m/s: on the core sim it
    # shifted in the hand as little as at 0.2 m/s (0.43 / 0.47 mm, 1.5 / 1.9 deg, none dropped,
    # 12 picks each; docs/regrasp_runner.md), and the carry took 2.6 instead of 5.2 sim s
    queue_carry_speed_m_s: 0.4
    # the empty hand's moves clear of the cube (to a pre-grasp pose, away from a released cube,
    # platform view, home) and the open before a grasp go faster; moves that hold or touch the
    # cube keep speed_m_s (a faster in-hand view move shook a fingertip grasp loose)
    transit_speed_m_s: 0.5
    transit_angular_speed_rad_s: 2.5
    pregrasp_open_speed_m_s: 0.1
    home_xyz_m: [0.40, 0.0, 0.35]
    tilt_tolerance_deg: 10.0
    max_in_hand_offset_mm: 60.0   # in-hand estimates farther from the hand centre are rejected
    perception_retries: 2
    view_yaw_deg: 30.0            # in-hand retries look from a hand turned by +- this
    pick_retries: 2
    refill_count: 0               # 0 = the scene's queue size
    clear_lost_on_refill: true    # a refill first removes the cubes lost before
    refill_after_loss: true       # after a cube is counted lost the queue is refilled (no piles of lost cubes)
    platform_rest_margin_mm: 10.0 # a platform estimate centred farther outside the top is of something else
    runner_captures: true
    platform_settle_s: 0.6        # a let-go cube falls and tumbles: look at the platform after this
    move_timeout_s: 30.0
    gripper_timeout_s: 10.0
    service_timeout_s: 20.0
    state_timeout_s: 2.0
    recorder_timeout_s: 30.0      # wall s (the simulated clock may not run yet at start)
    leftover_timeout_s: 5.0       # sim s: at start, for the drivers to end a killed runner's commands
    max_consecutive_failures: 20
    max_consecutive_faults: 2     # trials ended by a fault of the cell (clock stopped, driver gone)
    clock_stall_s: 3.0            # wall s a wait may see the clock stand still or its server gone
    command_retries: 1            # a command answered done without effect is sent again this often, then a fault
    recheck_before_use: true      # a cube measured in an earlier trial is measured again before use
    moved_tolerance_mm: 8.0       # a cube that moved farther since is a fault
    moved_tolerance_rad: 0.3
    capture_retries: 3            # a crop capture missing a camera's view is taken again
    platform_looks: 2             # looks at the platform that must agree
    max_platform_looks: 3
    s_next_looks: 2               # looks at s' from different views that must agree
    max_s_next_looks: 3
    look_agreement_mm: 4.0
    look_agreement_rad: 0.12
    # the report's sealed test set, fixed when the campaign starts: trials whose seed's SHA-256
    # falls below this fraction (regrasp.sealed; recorded in each trial's start event)
    sealed_test_fraction: 0.3
    shards: 1                     # set by `cell --shards N`: this runner runs every N-th trial id
    shard: 0                      # ... from this one on
    status_period_s: 1.0
    show_progress: true
    exit_when_done: true
    wait_for_recorder_topics: true

# The regrasp cell's overrides of config/sim.yaml (read after it).
sim_world:
  ros__parameters:
    tactile_hand: false           # no tactile hand driver in this cell: no parked hand either
    steps_per_tick: 96            # fewer ticks per sim s; moves and gripper commands end ticks early

bag_recorder:
  ros__parameters:
    bag_root: bags
    trial_event_topic: /trial_events
    topics:
      - /regrasp/trials:regrasp_cell_interfaces/msg/RegraspTrial
      - /regrasp/status:regrasp_cell_interfaces/msg/CellStatus
      - /sim/world_info:regrasp_cell_interfaces/msg/WorldInfo
      - /pose_estimator/estimates:regrasp_cell_interfaces/msg/PoseEstimate
      - /gripper/state:regrasp_cell_interfaces/msg/GripperState
      - /robot/tool_pose:geometry_msgs/msg/PoseStamped
      - /sim/faults:diagnostic_msgs/msg/DiagnosticStatus
    close_delay_s: 0.5
    discovery_period_s: 0.5
    max_buffered_messages: 20000
