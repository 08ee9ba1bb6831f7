# One lift of the stability test (paper 003, 4.2 steps 9-10): grasp at the run's best point
# with a perturbed object pose and hand placement, lift, hold, classify from the hand's sensors.
uint8 STABLE = 0                     # 3 or 4 fingertips in contact and the load held
uint8 PARTIAL = 1                    # only two fingertips (the thumb and one finger) holding
uint8 FAILURE = 2                    # not lifted or dropped

std_msgs/Header header
string campaign
uint64 trial_id
string object
string method
uint32 run
uint32 lift                          # 0-based lift index
float64[] x                          # m, commanded grasp in the object frame (best + hand noise)
float64[] hand_offset                # m, hand placement perturbation (along, across)
float64[] object_offset              # m, m, rad: object pose perturbation (x, y, yaw)
geometry_msgs/Point hand_position    # m, commanded palm position in the world frame
uint8 outcome                        # STABLE, PARTIAL or FAILURE
string outcome_name                  # stable, partial, failure
string reason
bool[] contacts_grasp                # fingertips in contact after the grasp force
bool[] contacts_hold_start           # ... when the lift ended
bool[] contacts_hold_end             # ... after the hold
float64 load_hold_start_n            # N, weight carried by the fingertips when the lift ended
float64 load_hold_end_n              # N, ... after the hold
float64 q_v                          # N^3, metric of the grasp before lifting
float64 hold_s                       # s, hold duration
float64 object_rise_true_m           # m, ground-truth rise of the object at the end, recorded only
