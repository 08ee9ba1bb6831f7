# One haptic exploration run of the haptic_explorer (paper 003, section 3.3).
string run_id
string method                        # grid, bo or ubo
float64[] bounds                     # m, probe box in the object frame: x_lo, x_hi, y_lo, y_hi
uint32 n_probes                      # probe budget
uint32 n_observed                    # probes told so far
bool done                            # n_observed == n_probes
bool has_pending                     # a suggested probe waits for its tell
