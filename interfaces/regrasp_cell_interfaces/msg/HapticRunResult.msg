# The end of one run of the haptic protocol: detection, the run's best grasp and its stability.
std_msgs/Header header
string campaign
uint64 trial_id
string object
string method
uint32 run
string run_id
uint64 seed
float64[] box_midpoint               # m, detected bounding-box midpoint (world)
float64[] box_extent                 # m, detected bounding-box size (grip axis, length, height)
float64[] probe_bounds               # m, probe box in the object frame: lo0, hi0, lo1, hi1
uint32 n_probes
float64[] best_x                     # m, recommended grasp in the object frame
float64[] best_world                 # m, its palm position (world x, y)
float64 best_score                   # the explorer's criterion value there
float64 best_observed                # N^3, the metric measured there
string best_criterion
uint32 n_lifts
uint32 stable
uint32 partial
uint32 failure
float64 success_rate                 # %, (stable + partial) / lifts
float64 stability_score              # eq. 4: (10 stable + 5 partial) / (10 lifts) x 100
string outcome                       # completed, or the failure outcome
string reason
