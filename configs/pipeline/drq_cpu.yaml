# @package _global_
# DRQ (thesis §4.3) on a 2-core CPU: 64x64 cameras, CNN 16-32-32-32 (model/sac_cpu.yaml), loss/drq.yaml.
defaults:
  - override /model: sac_cpu
  - override /loss: drq
pipeline:
  name: drq_cpu
  entry: peginsert.pipelines.sac.train
env:
  pixels: true
  image_size: 64
  l_xy_mm: 5.0      # §4.2.1: the chapter-4 training disturbance, as mvdeepmdp_cpu
  l_psi_deg: 15.0
train:
  total_env_steps: 20000
  # 2, not sac_cpu's 3: with its two critic copies an update costs ~2.2x a sac_cpu one (measured here, 1 thread,
  # batch 128, loaded machine: sac 249 ms, drq 591 ms, svea 521 ms), so the learner keeps pace with the
  # ~37 min that collecting 20k env steps takes (README) and the run stays under an hour.
  updates_per_batch: 2
