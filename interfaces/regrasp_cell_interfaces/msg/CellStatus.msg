# Periodic status of a cell, published by its trial runner on /<cell>/status.

builtin_interfaces/Time stamp
string cell
string campaign
string state              # current FSM state
uint64 trials_done        # trials recorded in this campaign, resumed ones included
uint64 trials_target      # campaign size; 0 means unbounded
float64 trials_per_s      # recent throughput in simulated-time-independent wall seconds
string last_outcome
string message
