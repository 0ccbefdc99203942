# @package _global_
# SAC with both cameras, sized to train on a 2-core CPU in about an hour.
defaults:
  - override /model: sac_cpu
pipeline:
  name: sac_cpu
  entry: peginsert.pipelines.sac.train
env:
  pixels: true
  image_size: 64
train:
  total_env_steps: 20000
  updates_per_batch: 3
