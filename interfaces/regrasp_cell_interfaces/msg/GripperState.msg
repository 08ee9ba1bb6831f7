# State of a parallel-jaw gripper, published by gripper_driver.
std_msgs/Header header
float64 gap_m
float64 effort            # N
bool object_held
bool busy
