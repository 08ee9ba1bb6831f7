# Parameters of the grasp-and-drop cell (paper 001, section 5; docs/grasp_drop.md). Loaded after
# sim.yaml, perception.yaml, grasp_density.yaml and box_planner.yaml: the sections below
# override theirs for this cell. Every parameter is declared by its node with a description.

sim_world:
  ros__parameters:
    # a bare floor (the table top) under 40 mm of foam the hand can push into (5.1), no cubes
    scene: "{platform: null, cubes: {count: 0}, table: {foam_depth_m: 0.04}}"

pose_estimator:
  ros__parameters:
    objects: [pan, knife, basket]
    camera_positions_m: []        # no in-hand estimates in this cell
    # ICP refines and scores fitness (cluster points within 4 mm of the model) against
    # model_max_points of the 20000 model points: the default 3000 are ~8 mm apart on the
    # large, thin-walled pan and basket, too sparse for 4 mm (docs/grasp_drop.md, pose audit).
    # With it the fitness at the true pose is 0.94-0.99 for all three objects, so the node's
    # default threshold separates good estimates (pose audit, docs/grasp_drop.md).
    model_points: 20000
    model_max_points: 20000
    fitness_threshold: 0.6

grasp_drop_runner:
  ros__parameters:
    use_sim_time: true
    cell: grasp_drop
    campaign: grasp_drop
    objects: [pan, knife, basket]
    # counted trials (s + e_r + e_p) per protocol phase and object; 0 skips a phase
    trials_initial: 100
    trials_demo: 0
    trials_empirical: 100
    trials_best: 50
    attempts_factor: 20.0         # a phase also ends after 20 x its target trials of any outcome
    seed: 0
    randomize_world: true
    initial_particles: 2000
    importance_weighting: 0       # the paper's C = K(mu, mu) / n_h (section 4.4)
    importance_constant: 0.0
    best_n: 100                   # grasps drawn, sorted by density, submitted in order (5.2)
    redrop_best_rejections: true  # best: re-drop (not counted) after a draw step iii rejected
    workspace_min_m: [0.15, -0.35, -0.02]   # wide enough for the floor to be a support plane
    workspace_max_m: [0.85, 0.45, 0.25]
    workspace_centre_xy_m: [0.50, 0.05]
    drop_spread_m: 0.08
    drop_height_m: 0.5            # about 50 cm (section 5.1)
    settle_s: 2.0
    approach_m: 0.08
    transit_height_m: 0.30        # down to the pre-grasp from this height
    lift_m: 0.15
    floor_z_m: 0.0
    object_margin_m: 0.004        # object points: 4 mm above the floor, near the aligned model
    planner_floor_z_m: -0.03      # the planner's floor "a few centimeters below" the real one (5.1)
    planner_max_object_points: 0
    model_points: 3000
    home_xyz_m: [0.0, 0.45, 0.45]      # arm out of the cameras' workspace box
    max_pose_failures: 3
    max_unreachable: 20           # unreachable / no-path grasps in a row, then a respawn
    speed_m_s: 0.0
    move_timeout_s: 30.0
    move_answer_grace_s: 2.0
    gripper_timeout_s: 10.0
    service_timeout_s: 30.0       # wall s: services compute while the sim runs on
    recorder_timeout_s: 30.0      # wall s
    leftover_timeout_s: 5.0       # sim s: at start, for the drivers to end a killed runner's commands
    max_consecutive_failures: 20
    max_consecutive_faults: 2     # trials ended by a fault of the cell (clock stopped, driver gone)
    clock_stall_s: 3.0            # wall s a wait may see the clock stand still or its server gone
    command_retries: 1            # a command answered done without effect is sent again this often, then a fault
    shards: 1                     # set by `cell --shards N`: this runner runs every N-th trial id
    shard: 0                      # ... from this one on
    status_period_s: 1.0
    show_progress: true
    exit_when_done: true

grasp_density_server:
  ros__parameters:
    max_particles: 20000
    bag_root: bags                # the recorder's: the empirical fit reads the campaign back

bag_recorder:
  ros__parameters:
    use_sim_time: true
    bag_root: bags
    trial_event_topic: /trial_events
    topics:
      - /grasp_drop/trials:regrasp_cell_interfaces/msg/GraspDropTrial
      - /grasp_drop/status:regrasp_cell_interfaces/msg/CellStatus
      - /sim/world_info:regrasp_cell_interfaces/msg/WorldInfo
      - /pose_estimator/estimates:regrasp_cell_interfaces/msg/PoseEstimate
      - /gripper/state:regrasp_cell_interfaces/msg/GripperState
      - /robot/tool_pose:geometry_msgs/msg/PoseStamped
      - /sim/ground_truth:regrasp_cell_interfaces/msg/ObjectPoses
    close_delay_s: 0.5
    discovery_period_s: 0.5
    max_buffered_messages: 20000
