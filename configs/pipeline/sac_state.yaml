# @package _global_
# SAC on pose, twist and wrench only (thesis §3.5.4 state-based agent).
defaults:
  - override /model: sac_state
  - override /buffer: prioritized_state
pipeline:
  name: sac_state
  entry: peginsert.pipelines.sac.train
env:
  pixels: false
train:
  total_env_steps: 12000
  updates_per_batch: 5
