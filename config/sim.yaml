# Parameters of the simulated cell hardware (config/sim.cell.yaml, config/pick_demo.cell.yaml).
# Every parameter is declared by its node with a description (docs/sim_nodes.md lists them).
# All nodes run on the simulated clock that sim_world publishes on /clock (use_sim_time is set
# per node: with a `/**` section, rcl lets a file's node section beat `cell --set` overrides).

sim_world:
  ros__parameters:
    use_sim_time: true
    world_name: cell
    scene: ""                 # "" = SceneConfig defaults; or a YAML mapping / a YAML file path
    seed: 0
    randomize: true
    tick_period_s: 0.0        # wall s between physics ticks; 0 = as fast as possible
    steps_per_tick: 48        # most steps per tick; a move or gripper command's end ends one early
    step_when_idle: true      # tick when no other callback of the process is ready (hops are free)
    tick_on_demand: true      # ... and only while sim time is awaited: no ticks during wall waits
    real_time_factor: 0.0     # 0 = unlimited
    ground_truth_rate_hz: 10.0
    sleep_threshold: 0.0      # > 0: resting free objects sleep (cheaper steps); 0 = never
    # the four-finger tactile hand, parked away from the arm's work area (x y z qx qy qz qw)
    tactile_hand_pose: [0.30, 0.45, 0.35, 1.0, 0.0, 0.0, 0.0]
    # fault injection, drawn from the world's seed (reseeded each trial); all 0 = no faults
    fault_camera_drop_per_frame: 0.0
    fault_gripper_ignore_per_command: 0.0
    fault_nudge_per_trial: 0.0
    fault_slow_driver_per_command: 0.0
    fault_dropped_message_per_message: 0.0   # /clock after a tick, /sim/ground_truth
    fault_nudge_distance_m: 0.01
    fault_nudge_window_s: 20.0             # sim s after the trial's randomize
    fault_slow_driver_delay_s: 1.0         # wall s; over the runners' clock_stall_s: a fault
    fault_gripper_dead_from_command: -1    # scripted: ignore every gripper command from this on

robot_driver:
  ros__parameters:
    use_sim_time: true
    world_name: cell
    joint_state_rate_hz: 10.0
    tool_pose_rate_hz: 10.0
    include_fingers: false
    default_speed_m_s: 0.2
    default_joint_speed_rad_s: 0.5
    default_angular_speed_rad_s: 1.0
    feedback_period_s: 0.1
    result_timeout_s: 10.0          # sim s a finished goal is kept (rclpy's default: 900)

gripper_driver:
  ros__parameters:
    use_sim_time: true
    world_name: cell
    state_rate_hz: 10.0
    default_force_N: 20.0
    default_speed_m_s: 0.05
    result_timeout_s: 10.0

depth_camera:
  ros__parameters:
    use_sim_time: true
    world_name: cell
    topic_prefix: /cameras
    fused_name: fused

tactile_hand_driver:
  ros__parameters:
    use_sim_time: true
    world_name: cell
    state_rate_hz: 10.0
    default_timeout_s: 10.0
    result_timeout_s: 10.0

# Used by the pick demo (config/pick_demo.cell.yaml).
bag_recorder:
  ros__parameters:
    use_sim_time: true
    bag_root: bags
    trial_event_topic: /trial_events
    topics:
      - /joint_states:sensor_msgs/msg/JointState
      - /robot/tool_pose:geometry_msgs/msg/PoseStamped
      - /gripper/state:regrasp_cell_interfaces/msg/GripperState
      - /cameras/fused/points:sensor_msgs/msg/PointCloud2
      - /cameras/cam0/points:sensor_msgs/msg/PointCloud2
      - /cameras/cam1/points:sensor_msgs/msg/PointCloud2
      - /cameras/cam2/points:sensor_msgs/msg/PointCloud2
      - /cameras/cam3/points:sensor_msgs/msg/PointCloud2
      - /sim/ground_truth:regrasp_cell_interfaces/msg/ObjectPoses
      - /sim/world_info:regrasp_cell_interfaces/msg/WorldInfo
    close_delay_s: 2.0
    discovery_period_s: 0.2

pick_demo:
  ros__parameters:
    use_sim_time: true
    campaign: pick_demo
    cell: sim
    timeout_s: 120.0
