# Defaults of ClutterGrasp-v0. Every gym.make kwarg overrides a key here.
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
  eye: [0.95, 0.0, 0.85]
  target: [0.5, 0.0, 0.0]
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
  time_limit: 150.0             # s (a guard: the episode ends when clear or after 15 attempts)
  lift_height: 0.10             # m above the pick height
  hold_time: 1.0                # s held between both fingers
  reward_mode: sparse           # sparse | dense
clutter:
  min_objects: 6
  max_objects: 12
  workspace: 0.5                # m, side of the square
  centre: [0.5, 0.0]
  max_attempts: 15
  spawn: stack                  # stack (objects placed just above what is below) | drop (from 6-50 cm)
