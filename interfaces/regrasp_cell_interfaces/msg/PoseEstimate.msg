# A pose estimate as pose_estimator publishes it (same fields as EstimatePose's response).
std_msgs/Header header
string object
bool success
uint8 failure              # EstimatePose.Response constants (NONE, NO_POINTS, ...)
string message
geometry_msgs/Pose pose
float64 fitness
float64 inlier_rmse_m
uint32 num_points
