# Parameters of the SE(3) grasp-density server (paper 001), docs/grasp_density_server.md.
# Every parameter is declared by the node with a description. The core works in mm and rad;
# requests and answers are in m (poses, clouds) in frame_id.

grasp_density_server:
  ros__parameters:
    use_sim_time: true
    model_folder: bags/models/grasp_density   # <object>.npz per object
    load_at_start: true
    frame_id: world
    max_samples: 10000            # most grasps per sample / best_achievable request
    max_queries: 100000           # most poses per evaluate / fit request
    max_cloud_points: 500000
    n_particles: 1000             # initial densities, when a request says 0
    max_particles: 20000
    sigma_t_mm: 10.0              # position bandwidth of initial densities (section 3.1)
    sigma_r_rad: 0.08726646259971647  # rotation bandwidth, 5 deg
    edge_radius_mm: 8.0
    cloud_voxel_mm: 2.0           # set_density clouds: one point per voxel first (<= edge_radius_mm / 3)
    segment_length_mm: 20.0
    reachability_service: /robot_driver/check_reachability
    reachability_batch: 50        # grasps per reachability call, in decreasing density
    reachability_timeout_s: 10.0  # wall s
    seed: 0
