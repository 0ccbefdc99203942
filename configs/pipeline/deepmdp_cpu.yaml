# @package _global_
# DEEPMDP (thesis §4.3) on a 2-core CPU: 64x64 cameras, CNN 16-32-32-32 + projection (model/sac_cpu_latent.yaml).
defaults:
  - override /model: sac_cpu_latent
  - override /loss: deepmdp
pipeline:
  name: deepmdp_cpu
  entry: peginsert.pipelines.sac.train
env:
  pixels: true
  image_size: 64
  l_xy_mm: 5.0      # §4.2.1: the chapter-4 training disturbance, as mvdeepmdp_cpu
  l_psi_deg: 15.0
train:
  total_env_steps: 20000
  # 2, as the other plug-in presets (sac_cpu: 3, mvdeepmdp_cpu: 1): an update costs ~1.4-1.7x a sac_cpu one
  # (measured here, 1 thread, batch 128, loaded machine: sac 246 ms, deepmdp 405 ms, dbc 350 ms), so the
  # learner keeps pace with the ~37 min that collecting 20k env steps takes (README).
  updates_per_batch: 2
