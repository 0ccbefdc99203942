# @package _global_
# SAC with both cameras at thesis sizes (128x128 images, CNN 32-64-128-256): meant for a GPU.
defaults:
  - override /model: sac
pipeline:
  name: sac
  entry: peginsert.pipelines.sac.train
env:
  pixels: true
  image_size: 128
train:
  total_env_steps: 50000
  updates_per_batch: 10
