# The haptic exploration cell of paper 003 (section 4.1): a table with a high-friction top (the
# paper's bubble wrap), no arm, platform or cubes (the four-finger tactile hand floats, the way
# the Allegro hand rides the UR5), and one Kinect-like depth camera 72 cm above the workspace,
# looking straight down. Read by sim_world (parameter `scene`, config/haptic_protocol.yaml).
with_robot: false
platform: null
cubes: {count: 0}
table:
  center_xy: [0.45, 0.0]
  size: [0.8, 0.8, 0.05]
  lateral_friction: 1.2
cameras:
  - name: kinect
    eye: [0.45, 0.0, 0.72]
    target: [0.45, 0.0, 0.0]
    up: [1.0, 0.0, 0.0]
    width: 320
    height: 240
    near_m: 0.3
    far_m: 2.0
