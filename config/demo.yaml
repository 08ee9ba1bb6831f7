# Parameters of the recording demo (see config/demo.cell.yaml). Every parameter is declared by
# its node with a description; `ros2 param describe` (on a ROS install) prints it.
bag_recorder:
  ros__parameters:
    bag_root: bags
    trial_event_topic: /trial_events
    topics:
      - /demo/cloud:sensor_msgs/msg/PointCloud2
      - /demo/cube_pose:geometry_msgs/msg/PoseStamped
    close_delay_s: 0.5
    discovery_period_s: 0.5
    max_buffered_messages: 10000

demo_campaign:
  ros__parameters:
    campaign: demo
    bag_root: bags
    trials: 50
    seed: 0
    points_per_cloud: 2000
    noise_m: 0.0015
    trial_period_s: 0.02
    recorder_timeout_s: 20.0
    show_progress: true
