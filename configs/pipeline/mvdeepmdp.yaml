# @package _global_
# MVDeepMDP (thesis chapter 4) at thesis sizes: 128x128 cameras, CNN 32-64-128-256, latent 128,
# gPoE 2x1024, transitions / reward 2x512: meant for a GPU. Sweeps, e.g. Fig. 4.5:
#   python scripts/train.py -m pipeline=mvdeepmdp fusion=gpoe,poe,moe,naive seed=0,1,2
defaults:
  - override /model: mvdeepmdp
  - override /loss: elbo
pipeline:
  name: mvdeepmdp
  entry: peginsert.pipelines.mvdeepmdp.train
env:
  pixels: true
  image_size: [512, 1024]   # raw frames of the thesis' 1024 x 512 cameras (height, width)
  l_xy_mm: 5.0      # §4.2.1: training disturbance of the initial pose (transfer is the focus)
  l_psi_deg: 15.0
env_transforms:             # /8 downsample, then square resize: 64 x 128 -> 128 x 128 (§3.1)
  - _target_: peginsert.components.transforms.ImageDownsample
    factor: 8
    size: 128
    in_keys: [camera_0, camera_1]
train:
  total_env_steps: 30000
  updates_per_batch: 10
