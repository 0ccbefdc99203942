seed: 3
env_transforms: []
threads: 1
progress: false
resume: auto
init_from: null
init_buffer: false
init_buffer_fraction: null
report:
  baselines_dir: outputs/baselines/part1_pcb1
env:
  part: part1
  board: null
  pixels: true
  image_size: 64
  l_xy_mm: 2.0
  l_psi_deg: 3.0
  curriculum: true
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
model:
  _target_: peginsert.components.sac.make_sac_modules
  _partial_: true
  image_keys:
  - camera_0
  - camera_1
  state_keys:
  - pose
  - twist
  - wrench
  image_channels:
  - 16
  - 32
  - 32
  - 32
  image_out: 128
  state_out: 64
  hidden:
  - 512
  - 512
  log_std_bounds:
  - -11.5
  - 1.6
  log_std_mapping: softclamp
  latent_dim: 128
loss:
  _target_: peginsert.components.dbc.make_dbc_updater
  _partial_: true
  gamma: 0.95
  tau: 0.01
  alpha_init: 0.01
  target_entropy: null
  lr: 0.0003
  alpha_lr: 0.0003
  alpha_betas:
  - 0.5
  - 0.999
  actor_update_every: 2
  max_grad_norm: null
  hidden:
  - 512
  - 512
  bisim_coef: 0.5
  min_std: 0.0001
  representation_lr: 0.0003
  weight_decay: 0.01
  metric_form: paper
buffer:
  _target_: peginsert.components.replay.FrameOncePrioritizedReplayBuffer
  image_keys:
  - camera_0
  - camera_1
  capacity: 50000
  alpha: 0.6
  beta: 0.4
  batch_size: 128
  storage: tensor
collector:
  mode: async
  num_actors: 1
  frames_per_batch: 10
  init_random_frames: 400
logger:
  backends:
  - csv
  - tensorboard
eval:
  trials: 30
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
  progress: true
  workers: 1
  record_video: true
train:
  total_env_steps: 20000
  max_episodes: null
  stop_after_successes: null
  learning_starts: 400
  updates_per_batch: 3
  log_every_env_steps: 500
  checkpoint_every_env_steps: 5000
  save_buffer: true
  success_window: 50
fusion:
  name: gpoe
  module:
    _target_: peginsert.components.fusion.GPoE
    _partial_: true
    hidden_dim: 1024
    num_layers: 2
    weight_input: joint
ablation:
  name: none
  no_reward: false
  no_views: false
  no_joint_gpoe: false
  detach_next_posterior: false
state_processing:
  name: independent
  mode: independent
  state_keys:
  - pose
  - twist
  - wrench
pipeline:
  name: dbc_cpu
  entry: peginsert.pipelines.sac.train
