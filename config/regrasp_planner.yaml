# Parameters of the regrasp planner (issue 24, paper 000); regrasp_cell/nodes/regrasp_planner.py
# declares every one with its description, docs/regrasp_planner.md says how the planner works.
# `.venv/bin/regrasp_planner --ros-args --params-file config/regrasp_planner.yaml`

regrasp_planner:
  ros__parameters:
    model_path: bags/models/regrasp     # the model server's model_path
    simulator_model_path: bags/models/regrasp_nominal  # fitted to a nominal-world campaign
    max_regrasps: 5                     # largest K of a request
    max_states: 10000                   # state samples of a request
    action_low: [0.0, 15.0, 0.0]        # d_mm, z_mm, alpha_rad (the runner's action ranges)
    action_high: [60.0, 60.0, 1.5707963267948966]
    n_actions: 32                       # candidate actions per step (Sobol set)
    beam_width: 4
    n_particles: 16                     # particles during the search
    n_eval_particles: 64                # fresh particles the chosen plan is evaluated with
    lookahead_weight: 0.5
    lookahead_spread: 3.0               # in goal tolerances
    min_step_gain: 0.01
    seed: 0
    candidate_rounds: 8                 # Sobol draws of n_actions to find feasible candidates
    # feasibility guard (every variant): the hand's finger and body boxes in the action's
    # plane (hand x, hand z from the TCP; the panda's collision meshes in pybullet_data), swept
    # over the approach, grasp and lift, must stay clearance_mm above the platform top
    feasibility_guard: true
    scene: ""                           # the cell's scene ('' = the defaults): the platform
    finger_half_width_mm: 10.5
    finger_z_mm: [-46.6, 7.2]
    palm_half_width_mm: 31.6
    palm_z_mm: [-130.9, -39.0]
    clearance_mm: 0.0
    approach_mm: 60.0                   # the runner's approach_mm
    lift_mm: 80.0                       # the runner's lift_mm
    c_mm: 30.0                          # geometric model (V.A), as config/regrasp_validation.yaml
    w_mm: 50.0
    g_mm: 15.0
