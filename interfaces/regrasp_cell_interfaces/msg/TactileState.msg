# Fingertip sensing of a multi-finger tactile hand (frame in header.frame_id, normally world).
std_msgs/Header header
string[] fingers                      # e.g. thumb, index, middle, ring
geometry_msgs/Vector3[] forces        # N, net contact force on each fingertip
bool[] in_contact
# Individual contact points (for grasp wrench space metrics), any number per finger.
uint32[] contact_finger               # index into fingers
geometry_msgs/Point[] contact_points
geometry_msgs/Vector3[] contact_normals   # unit, from fingertip into the object
geometry_msgs/Pose hand_pose
string state                          # open, opening, closing, grasping, stopped
