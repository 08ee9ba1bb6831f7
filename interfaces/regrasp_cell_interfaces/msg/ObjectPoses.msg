# Ground-truth object poses published by sim_world (for evaluation and recording only).
std_msgs/Header header
string[] names
geometry_msgs/Pose[] poses
