# Defaults of ConveyorGrasp-v0. Every gym.make kwarg overrides a key here.
obs_mode: rgbd          # rgbd | state (state drops the images)
objects: seen           # seen | similar | novel | all | a folder of .urdf/.obj files
sim:
  physics_hz: 240.0
  control_hz: 20.0
  solver_iterations: 10
  gravity: -9.81
robot:
  control_mode: ee_twist        # ee_twist | joint_velocity
  max_linear_speed: 0.85        # m/s at |action| = 1 (the Panda's 1.7 m/s derated by half)
  max_angular_speed: 2.0        # rad/s at |action| = 1
  joint_speed_fraction: 1.0     # of the URDF joint speed limits
  dls_damping: 0.05             # damped least squares lambda
  gripper_force: 40.0           # N per finger
  gripper_speed: 0.1            # m/s per finger
  finger_friction: 1.2
  home: [0.0, -0.6, 0.0, -2.4, 0.0, 1.8, 0.785]
camera:
  mount: fixed                  # fixed | wrist
  width: 640
  height: 360
  fov_y_deg: 50.0
  eye: [0.95, 0.0, 0.62]
  target: [0.5, 0.0, 0.05]
  wrist_offset: [0.05, 0.0, -0.05]   # in the hand frame, m
  wrist_pitch_deg: 20.0
  near: 0.05
  far: 3.0
  renderer: auto                # auto | raycast | tiny (PyBullet TinyRenderer)
  depth_noise: 0.0              # m, std of Gaussian noise on depth
  dropout: 0.0                  # fraction of pixels with no reading
  latency_steps: 0              # control steps between capture and delivery
  frame_every: 1                # control steps per frame
  sensor: ideal                 # ideal | stereo (active-stereo artefacts, dyngrasp.sensor_model)
  depth_layout: hw              # hw: depth (H, W) | hw1: (H, W, 1), the image layout for CNN policies
task:
  time_limit: 25.0              # s
  lift_height: 0.10             # m above the pick height
  hold_time: 1.0                # s held between both fingers
  reward_mode: sparse           # sparse | dense
conveyor:
  speed: 0.05                   # m/s, in (0, 1.0]
  motion: constant              # constant | stop_and_go | varying | curved
  num_objects: 3
  spacing: 0.3                  # m between objects along the belt
  lateral_range: 0.08           # m, +- offset across the belt
  belt_x: 0.5                   # m, belt centre line in front of the robot
  belt_width: 0.3
  belt_height: 0.06             # m, belt surface above the floor
  start_y: -0.55                # m, where the first object enters
  reach_y: 0.45                 # m, past this an object has left the reachable region
  go_time: 3.0                  # s (stop_and_go)
  stop_time: 1.5                # s (stop_and_go)
  vary_range: [0.4, 1.6]        # x speed (varying)
  curve_radius: 0.55            # m around the robot base (curved)
