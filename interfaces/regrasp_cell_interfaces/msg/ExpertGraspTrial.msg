# One recorded trial of the expert-grasping evaluation (paper 002, Sec. IV), published by
# expert_grasp_runner just before TRIAL_ENDED. SI units (m, rad, s), frame world.
std_msgs/Header header
string campaign
uint64 trial_id
uint64 seed                       # the trial's world seed (hidden parameters)
string method                     # expert (tree + planner) or baseline (top box, centre, shortest side)
string object_name                # catalog object (regrasp_cell.sim.objects, category expert)
uint32 placement                  # placement index of the object (0..placements-1)
float64[3] placement_xy_yaw       # the seeded placement: x (m), y (m), yaw (rad)
string outcome                    # success, dropped, missed, plan_failed, perception_failed, execution_failed
string reason                     # why (planner reason, failed step, ...)
bool success                      # decided from the gripper: fingers apart after the lift
float64 gap_after_lift_m          # finger gap after the lift (m)
float64 effort_after_lift         # grip force after the lift (N)
geometry_msgs/Pose grasp          # executed TCP pose (world)
uint32 object_points              # object cloud size after table removal
uint32 environment_points         # table (environment) cloud size
uint32 n_boxes                    # boxes of the decomposition
uint32 box_rank                   # rank of the grasped box (Alg. 2)
string face                       # face and side of the grasp (expert) or "center"
string side
float64 plan_ms                   # planner time (ms)
# ground truth from the simulator: for audit only, never used for the outcome
geometry_msgs/Pose object_pose_before
geometry_msgs/Pose object_pose_after
float64 true_rise_m               # object's rise during the lift (m)
string hidden_params_json
float64 duration_s                # simulated seconds the trial took
float64 wall_duration_s
