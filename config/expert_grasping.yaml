# Parameters of the expert-grasping evaluation cell (paper 002, Sec. IV; docs/expert_grasping.md).
# Loaded after sim.yaml and box_planner.yaml by config/expert_grasping.cell.yaml, so the sections
# here override theirs. Every parameter is declared by its node with a description.

sim_world:
  ros__parameters:
    # the evaluation table: no platform, no cube queue, two depth cameras (the paper's two D415s)
    scene: |
      platform: null
      cubes: {count: 0}
      cameras:
        - {name: cam0, eye: [1.0, 0.40, 0.60], target: [0.5, 0.0, 0.05]}
        - {name: cam1, eye: [0.15, -0.50, 0.65], target: [0.5, 0.0, 0.05]}

box_grasp_planner:
  ros__parameters:
    expert_tree_path: bags/models/expert/expert_tree.npz   # written by expert_demonstrate

# the ablation's planners: named instances of box_grasp_planner. ROS gives a renamed node only
# its own section (and /**), never box_grasp_planner's: every value that differs from the
# declared defaults is repeated here (and the hand's opening in expert_grasping_wide.yaml)
box_grasp_planner_centered:      # method 'centered': Algorithms 1-3 without the tree
  ros__parameters:
    use_sim_time: true
    expert_tree_path: ""
box_grasp_planner_geometric:     # method 'geometric_checked': centre grasps, Alg. 3's checks
  ros__parameters:
    use_sim_time: true
    candidate_rule: box_center

bag_recorder:
  ros__parameters:
    bag_root: bags
    trial_event_topic: /trial_events
    topics:
      - /expert/trials:regrasp_cell_interfaces/msg/ExpertGraspTrial
      - /expert/object_cloud:sensor_msgs/msg/PointCloud2
      - /expert/environment_cloud:sensor_msgs/msg/PointCloud2
      - /cameras/fused/points:sensor_msgs/msg/PointCloud2
      - /box_grasp_planner/boxes:visualization_msgs/msg/MarkerArray
      - /gripper/state:regrasp_cell_interfaces/msg/GripperState
      - /robot/tool_pose:geometry_msgs/msg/PoseStamped
      - /sim/world_info:regrasp_cell_interfaces/msg/WorldInfo
      - /sim/ground_truth:regrasp_cell_interfaces/msg/ObjectPoses
    close_delay_s: 0.5
    discovery_period_s: 0.5

expert_grasp_runner:
  ros__parameters:
    use_sim_time: true
    cell: expert
    campaign: expert_grasping
    objects: []                   # [] = the 21 "expert" objects of regrasp_cell.sim.objects
    placements_per_object: 5      # paper: 5 per object, 105 grasps per method
    methods: [expert, centered, geometric, geometric_checked]
    max_trials: 0                 # 0 = every placement with every method (420 trials)
    seed: 0
    randomize_world: true
    x_range_m: [0.42, 0.58]
    y_range_m: [-0.12, 0.12]
    settle_s: 1.0
    spawn_clearance_m: 0.005
    cameras: [cam0, cam1]
    roi_min_m: [0.15, -0.45, -0.02]
    roi_max_m: [0.85, 0.45, 0.45]
    plane_distance_m: 0.004
    plane_min_points: 500
    plane_min_extent_m: 0.2
    above_plane_m: 0.006
    cluster_eps_m: 0.012
    cluster_min_points: 10
    touch_m: 0.02
    planner_service: /box_grasp_planner/plan                        # expert and geometric
    centered_planner_service: /box_grasp_planner_centered/plan      # centered
    geometric_planner_service: /box_grasp_planner_geometric/plan    # geometric_checked
    approach_m: 0.08
    open_width_m: 0.08            # the Panda hand's stroke (expert_grasping_wide.yaml: 0.14)
    min_grasp_z_m: 0.004
    grip_force_N: 40.0
    lift_m: 0.15                  # paper: 150 mm in 5.5 s
    lift_s: 5.5
    speed_m_s: 0.25
    move_timeout_s: 15.0
    gripper_timeout_s: 10.0
    service_timeout_s: 30.0
    state_timeout_s: 2.0
    recorder_timeout_s: 30.0
    leftover_timeout_s: 5.0  # sim s: at start, for the drivers to end a killed runner's commands
    max_consecutive_failures: 20  # cell failures in a row (world, capture, timeouts) that end it
    max_consecutive_faults: 2     # trials ended by a fault of the cell (clock stopped, driver gone)
    clock_stall_s: 3.0            # wall s a wait may see the clock stand still or its server gone
    command_retries: 1            # a command answered done without effect is sent again this often, then a fault
    shards: 1                     # set by `cell --shards N`: this runner runs every N-th trial id
    shard: 0                      # ... from this one on
    status_period_s: 1.0          # /expert/status period (wall s)
    show_progress: true
    exit_when_done: true
