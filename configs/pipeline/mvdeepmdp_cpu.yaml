# @package _global_
# MVDeepMDP on a 2-core CPU: 64x64 cameras, CNN 16-32-32-32, latent 128 (model/mvdeepmdp_cpu.yaml).
# One update per 10-step batch: an MVDeepMDP update costs a few times a SAC update (scripts/bench_learner.py).
defaults:
  - override /model: mvdeepmdp_cpu
  - override /loss: elbo
pipeline:
  name: mvdeepmdp_cpu
  entry: peginsert.pipelines.mvdeepmdp.train
env:
  pixels: true
  image_size: 64
  l_xy_mm: 5.0      # §4.2.1
  l_psi_deg: 15.0
train:
  total_env_steps: 20000
  updates_per_batch: 1
