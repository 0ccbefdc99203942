# @package _global_
# PAD (thesis §4.3) on a 2-core CPU: 64x64 cameras, CNN 16-32-32-32 (model/sac_cpu.yaml), loss/pad.yaml.
defaults:
  - override /model: sac_cpu
  - override /loss: pad
pipeline:
  name: pad_cpu
  entry: peginsert.pipelines.sac.train
env:
  pixels: true
  image_size: 64
  l_xy_mm: 5.0      # §4.2.1: the chapter-4 training disturbance, as mvdeepmdp_cpu
  l_psi_deg: 15.0
train:
  total_env_steps: 20000
  # 2, as the other plug-in presets (sac_cpu: 3): an update costs ~2x a sac_cpu one, the inverse dynamics
  # differentiating the next observation's encoding too (measured here, 1 thread, batch 128, loaded machine:
  # sac 321 ms, pad 638 ms), so the learner keeps pace with the ~37 min of collecting 20k env steps (README).
  updates_per_batch: 2
