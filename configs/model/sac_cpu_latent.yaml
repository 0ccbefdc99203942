# DeepMDP / DBC on a 2-core CPU: model/sac_cpu.yaml's encoder + the projection layer to a 128-d latent.
defaults:
  - sac_cpu
  - _self_
latent_dim: 128
