# One recorded grasp-and-drop trial (paper 001, section 5.1), published by grasp_drop_runner
# just before TRIAL_ENDED. Poses in m (REP 103); densities in the core's 1/mm^3 per unit S^3.
std_msgs/Header header
string campaign
uint64 trial_id
uint64 seed
string object                          # catalog name of the object
string mode                            # initial, demo (demonstration-based initial), empirical, best
uint32 phase                           # index of the protocol phase (object x mode) of the trial
string outcome                         # success, empty, collision, dropped, planner_collision,
                                       # unreachable, no_path, pose_failed, respawned, failed
string error_class                     # s, e_r, e_p, or empty when the trial is not counted
string reason
bool grasp_valid                       # false when no grasp was produced (pose failure)
geometry_msgs/Pose grasp_object        # the grasp in the perceived object frame (m)
geometry_msgs/Pose grasp_world         # the same grasp in the world frame (m)
float64 density                        # d(x) of the grasp under the density it came from
uint32 rejected                        # best mode: higher-density grasps rejected before it
bool pose_valid
geometry_msgs/Pose object_perceived    # the pose estimate the grasp was aligned to (m)
float64 fitness                        # pose-estimation fitness
geometry_msgs/Pose object_true         # ground truth from the simulator, for evaluation only
bool object_true_valid
float64 finger_gap_m                   # gap measured after the close (and after the lift)
string hidden_params_json
float64 duration_s                     # simulated seconds
float64 wall_duration_s
