# @package _global_
# SAC with both cameras at thesis sizes (128x128 images, CNN 32-64-128-256): meant for a GPU.
defaults:
  - override /model: sac
pipeline:
  name: sac
  entry: peginsert.pipelines.sac.train
env:
  pixels: true
  image_size: [512, 1024]   # raw frames of the thesis' 1024 x 512 cameras (height, width)
env_transforms:             # /8 downsample, then square resize: 64 x 128 -> 128 x 128 (§3.1)
  - _target_: peginsert.components.transforms.ImageDownsample
    factor: 8
    size: 128
    in_keys: [camera_0, camera_1]
train:
  total_env_steps: 50000
  updates_per_batch: 10
