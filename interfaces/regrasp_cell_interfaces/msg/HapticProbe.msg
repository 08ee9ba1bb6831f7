# One probe of a haptic exploration run (paper 003, 4.2 steps 4-8): the hand closed at x until
# contact, applied the grasp force, and the metric was computed from the fingertip sensors.
std_msgs/Header header
string campaign
uint64 trial_id                      # the run's trial (one trial = detect, explore, lifts)
string object                        # catalog name of the object
string method                        # grid, bo or ubo
uint32 run                           # run of this object and method (0-based)
string run_id                        # the haptic_explorer run id
uint32 probe                         # 0-based probe index within the run
float64[] x                          # m, probe position in the object frame (along, across)
geometry_msgs/Point hand_position    # m, commanded palm position in the world frame
float64 q_v                          # N^3, force wrench space volume (eq. 2); the observation
uint32 n_contacts
float64 gws_epsilon                  # Miller-Allen epsilon of the 6-D grasp wrench space
float64 gws_volume
bool force_closure
string reason                        # why q_v or the GWS is 0
TactileState tactile                 # the reading the metric was computed from
float64[] best_x                     # m, the run's recommended grasp after this observation
float64 best_score
geometry_msgs/Pose object_pose_true  # ground truth at the probe, recorded only
