# Parameters of the box-decomposition grasp planner (paper 002; see
# regrasp_cell/nodes/box_grasp_planner.py for every parameter and its description, and
# docs/box_grasp_planner.md).
box_grasp_planner:
  ros__parameters:
    use_sim_time: true
    frame_id: world
    expert_tree_path: ""          # ExpertTree npz; "" = geometric CenteredPredictor
    candidate_rule: predicted     # predicted (48 from the predictor) | box_center (fair baseline)
    centered_depth_mm: 20.0
    check_reachability: true
    reachability_service: /robot_driver/check_reachability
    reachability_timeout_s: 5.0   # wall s
    position_tolerance_m: 0.0     # 0 = the driver's default
    orientation_tolerance_rad: 0.0
    # MVBB split rule: the paper's t = 5e-5, read as the smaller half's volume in m^3
    split_t: 5.0e-5
    split_t_meaning: min_child_volume_m3
    split_min_rel_gain: 0.1
    split_min_points: 10
    t_recovery: [2.5e-5, 1.0e-4]  # the paper's recovery: other values of t, in turn
    # automatic t per cloud (issue 23; box_grasping/split_t.py): 'auto' tries these values of t
    # in increasing description length of their decompositions (t_recovery then unused)
    split_t_mode: fixed           # fixed (the paper) | auto
    auto_t_candidates: [5.0e-5, 2.5e-5, 1.0e-4, 1.0e-5, 2.0e-4]  # ties: the first listed
    auto_t_noise_m: 0.002         # m: sim cameras sigma 1.3-1.9 mm at 0.6-1 m, 1 mm steps
    # Algorithm 3 collision thresholds (points inside the hand boxes)
    max_object_hits: 5
    max_env_hits: 5
    max_object_points: 6000
    max_env_points: 30000
    min_object_points: 20
    max_boxes: 16
    # the Panda hand (m)
    gripper_opening_m: 0.08
    finger_length_m: 0.045
    tip_beyond_tcp_m: 0.01
    palm_extent_m: [0.065, 0.205, 0.06]
    finger_extent_m: [0.022, 0.018]
    up: [0.0, 0.0, 1.0]
    seed: 0
