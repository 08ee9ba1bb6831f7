# Parameters of the haptic exploration server (paper 003, sections 3.2 and 3.3).
# Every parameter is declared by the node with a description (docs/haptic_explorer.md).
# Units: probe positions in m (object frame), covariances in m^2, forces in N, Q_v in N^3.

haptic_explorer:
  ros__parameters:
    use_sim_time: true
    run_store_dir: bags/haptic_runs     # one JSON file per run; a restart continues the runs
    default_n_probes: 50                # the paper's budget of 50 probes per exploration
    max_n_probes: 1000
    default_input_noise_cov: [1.0e-4, 0.0, 0.0, 1.0e-4]   # UBO Sigma_x: 1 cm placement error
    kappa: 1.0                          # UBO sigma points (eq. 3)
    n_initial: 10                       # BO/UBO Latin-hypercube probes before the GP
    xi: 0.02                            # BO/UBO initial EI margin (decays to 0 at the last probe)
    grid_shuffle: true
    friction_coefficient: 0.5           # GWS friction cones of the metric helper
    friction_cone_edges: 8
    min_force_n: 0.05                   # N, a fingertip below this is not a contact
