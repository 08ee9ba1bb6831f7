# One recorded trial of the regrasp cell (paper 000), published by its trial runner just before
# TRIAL_ENDED. Units follow the paper: x, y, d, z in mm; theta, alpha in rad.
uint8 IN_HAND = 0          # s, a -> grasped, s'  (first row of Table I)
uint8 PLATFORM = 1         # cube on the platform, pick action a -> grasped (second row)

std_msgs/Header header
string campaign
uint64 trial_id
uint64 seed
uint8 condition

float64[3] s               # measured state before: in hand (x, y, theta) or on the platform
float64[3] a               # action (d, z, alpha) relative to the platform edge
bool grasped
bool s_next_valid          # false when not grasped or not measurable
float64[3] s_next          # measured in-hand state after
string outcome             # grasped, on_platform, lost, out_of_plane, perception_failed, ...
string reason

float64 fitness_before     # pose-estimation fitness of the measurements
float64 fitness_after
float64[3] s_true          # ground truth from the simulator, for evaluation only
float64[3] s_next_true
bool s_next_true_valid
string hidden_params_json  # the trial's randomized world
float64 duration_s         # simulated seconds the trial took
float64 wall_duration_s
