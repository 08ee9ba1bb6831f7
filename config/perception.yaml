# Parameters of the pose estimator in the simulated cells (see regrasp_cell/nodes/pose_estimator.py
# for every parameter and its description).
pose_estimator:
  ros__parameters:
    use_sim_time: true
    frame_id: world
    objects: [cube]
    cube_size_m: 0.05
    capture_service: /depth_camera/capture
    capture_timeout_s: 10.0
    max_cloud_points: 400000      # given or captured clouds (four 320 x 240 views: 307200)
    # centres of the default scene's four cameras (regrasp_cell.sim.scene): enables the
    # visibility-aware refinement of in-hand estimates
    camera_positions_m: [1.346, 0.358, 0.75, 0.192, 0.896, 0.75, -0.346, -0.258, 0.75,
                         0.808, -0.796, 0.75]
    fitness_threshold: 0.6
    seed: 0
