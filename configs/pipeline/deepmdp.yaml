# @package _global_
# DEEPMDP (thesis §4.3) at thesis sizes (128x128 cameras, CNN 32-64-128-256, model/sac_latent.yaml): for a GPU.
defaults:
  - override /model: sac_latent
  - override /loss: deepmdp
pipeline:
  name: deepmdp
  entry: peginsert.pipelines.sac.train
env:
  pixels: true
  image_size: [512, 1024]   # raw frames of the thesis' 1024 x 512 cameras (height, width)
  l_xy_mm: 5.0              # §4.2.1: the chapter-4 training disturbance, as MVDeepMDP
  l_psi_deg: 15.0
env_transforms:             # /8 downsample, then square resize: 64 x 128 -> 128 x 128 (§3.1)
  - _target_: peginsert.components.transforms.ImageDownsample
    factor: 8
    size: 128
    in_keys: [camera_0, camera_1]
train:
  total_env_steps: 30000
  updates_per_batch: 10
