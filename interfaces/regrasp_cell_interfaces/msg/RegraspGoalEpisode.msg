# One closed-loop episode of the regrasp_goal cell (issue 24), published by its runner when the
# episode ends: a cube from the queue, regrasps chosen by a planner until the cube is in the goal
# region, the cube is lost or K regrasps are spent. Its regrasps are RegraspTrial records on
# /regrasp/trials (trial_ids). Units as paper 000: x, y in mm, theta in rad.
std_msgs/Header header
string campaign
uint64 episode_id
string planner               # data_driven, geometric or random
float64[3] goal              # x_mm, y_mm, theta_rad
float64[3] goal_tolerance    # x_tol_mm, y_tol_mm, theta_tol_rad
uint32 max_regrasps          # K
float64[3] s_start           # measured in-hand state the episode started from
uint32 regrasps              # regrasps executed
bool reached                 # the measured state reached the goal with the cube held
string outcome               # reached, dropped, out_of_plane, k_spent, infeasible, failed
string reason
float64 predicted_success    # the first plan's probability of reaching the goal within K
float64[] step_predicted     # before each regrasp: the plan's probability within the K left
uint64[] trial_ids
