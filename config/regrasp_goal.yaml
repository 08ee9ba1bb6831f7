# Parameters of the closed-loop regrasp_goal cell (issue 24): its trial runner (the regrasp
# runner's parameters, config/regrasp.yaml, plus the episode's) and its recorder; the planner's
# are config/regrasp_planner.yaml. regrasp_cell/regrasp/goal_trials.py declares every runner
# parameter with its description; docs/regrasp_planner.md says how the cell works. Units as
# config/regrasp.yaml.

regrasp_goal_runner:
  ros__parameters:
    use_sim_time: true
    cell: regrasp_goal
    campaign: regrasp_goal
    trials: 2000                  # a cap on regrasp trials; the episodes decide
    episodes: 20
    planner: data_driven          # data_driven, geometric, simulator or random
    max_regrasps: 3               # K
    success_threshold: 0.0        # the best plan is executed either way
    # goal centres x_mm, y_mm, theta_rad, one triplet each: centred, and offsets that need more
    # than one regrasp; episode k takes goal k mod 3
    goals: [0.0, -10.0, 0.0, 15.0, -10.0, 0.3, -15.0, -20.0, -0.3]
    goal_tolerance: [8.0, 6.0, 0.2]
    dispose_cubes: true
    seed: 0
    scene: ""
    object: cube
    randomize_world: true
    action_d_mm: [0.0, 60.0]
    action_z_mm: [15.0, 60.0]
    action_alpha_rad: [0.0, 1.5707963267948966]
    place_d_mm: 30.0
    place_height_mm: 60.0
    place_alpha_rad: 1.5707963267948966
    place_along_edge_mm: 0.0
    platform_pick_d_spread_mm: 30.0
    approach_mm: 60.0
    lift_mm: 80.0
    speed_m_s: 0.0
    angular_speed_rad_s: 2.0
    queue_carry_speed_m_s: 0.4
    transit_speed_m_s: 0.5
    transit_angular_speed_rad_s: 2.5
    pregrasp_open_speed_m_s: 0.1
    home_xyz_m: [0.40, 0.0, 0.35]
    tilt_tolerance_deg: 10.0
    max_in_hand_offset_mm: 60.0
    perception_retries: 2
    view_yaw_deg: 30.0
    pick_retries: 2
    refill_count: 0
    clear_lost_on_refill: true
    refill_after_loss: true
    platform_rest_margin_mm: 10.0
    runner_captures: true
    platform_settle_s: 0.6
    move_timeout_s: 30.0
    gripper_timeout_s: 10.0
    service_timeout_s: 20.0
    state_timeout_s: 2.0
    recorder_timeout_s: 30.0
    leftover_timeout_s: 5.0
    max_consecutive_failures: 20
    max_consecutive_faults: 2
    clock_stall_s: 3.0
    command_retries: 1
    status_period_s: 1.0
    show_progress: true
    exit_when_done: true
    wait_for_recorder_topics: true

bag_recorder:
  ros__parameters:
    bag_root: bags
    trial_event_topic: /trial_events
    topics:
      - /regrasp/trials:regrasp_cell_interfaces/msg/RegraspTrial
      - /regrasp_goal/episodes:regrasp_cell_interfaces/msg/RegraspGoalEpisode
      - /regrasp_goal/status:regrasp_cell_interfaces/msg/CellStatus
      - /sim/world_info:regrasp_cell_interfaces/msg/WorldInfo
      - /pose_estimator/estimates:regrasp_cell_interfaces/msg/PoseEstimate
      - /gripper/state:regrasp_cell_interfaces/msg/GripperState
      - /robot/tool_pose:geometry_msgs/msg/PoseStamped
      - /sim/faults:diagnostic_msgs/msg/DiagnosticStatus
    close_delay_s: 0.5

sim_world:
  ros__parameters:
    tactile_hand: false
    steps_per_tick: 96
