# Thesis §4.1 / Table A.2: per-modality stochastic encoders (CNN 32-64-128-256 for the cameras,
# 2x512 LayerNorm+SiLU MLPs for the states) -> 128-d Gaussians, fusion (group `fusion`), per-modality
# latent transitions 2x512, shared reward decoder 2x512 (sigma 0.2). Shapes come from the env specs.
# The pipeline adds `fusion` (group `fusion`), `joint_transition` (group `ablation`) and the state
# keys follow the env-side state processing (group `state_processing`).
_target_: peginsert.components.mvdeepmdp.make_mvdeepmdp
_partial_: true
image_keys: [camera_0, camera_1]
state_keys: ${state_processing.state_keys}
latent_dim: 128
embedding_dim: 128
image_channels: [32, 64, 128, 256]
transition_hidden: [512, 512]
reward_hidden: [512, 512]
joint_transition_hidden: [512, 512]   # the feed-forward joint transition of ablation no_joint_gpoe
reward_std: 0.2
encoder_kwargs:
  state_hidden: [512, 512]
