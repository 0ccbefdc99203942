# MVDeepMDP sized for a 2-core CPU: 64x64 cameras (set by the preset), CNN 16-32-32-32, latent 128.
# The latent stays at the thesis value: measured here (torch 2.14.1, 1 thread, batch 128, 64x64,
# loaded machine, noisy) a full update takes ~0.44 s with latent 128 and ~0.38 s with 64 (-14 %),
# ~2x an encode-once pixel SAC update (scripts/bench_learner.py: mvdeepmdp_vs_sac_time_ratio);
# the CNN and the 2x512 / 2x1024 heads dominate. Override model.latent_dim / model.embedding_dim to trade.
defaults:
  - mvdeepmdp
  - _self_
image_channels: [16, 32, 32, 32]
latent_dim: 128
embedding_dim: 128
