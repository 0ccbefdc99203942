env:
  part: part1
  board: null
  pixels: false
  image_size: 64
  grasp_noise_mm: 0.5
  grasp_noise_deg: 3.0
  target_error_mm: 2.0
  target_error_deg: 3.0
  pose_noise_mm: 0.03
  pose_noise_deg: 0.02
  wrench_noise_n: 0.1
  wrench_noise_nmm: 5.0
  camera_fovy_deg: 30.0
  camera_tilt_deg: 45.0
policy:
  _target_: peginsert.components.baselines.RandomSearch
  _partial_: true
  step_x_mm: 0.5
  step_y_mm: 0.5
  seed: 0
  force_target_n: 2.0
  force_kp: 0.5
  force_ki: 0.5
  position_gain: 1.0
  track_waypoints: true
eval:
  trials: 300
  test_cases:
  - 1
  - 2
  - 3
  - 4
  - 5
  - 6
  - 7
  seed: 0
  parts: null
  boards: null
  progress: false
  workers: 1
  record_video: true
method_name: null
