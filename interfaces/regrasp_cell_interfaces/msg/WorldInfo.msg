# The simulated world's seed and hidden "real world" parameters (JSON), latched by sim_world.
std_msgs/Header header
uint64 seed
bool randomized
string hidden_params_json
