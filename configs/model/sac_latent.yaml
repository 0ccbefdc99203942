# DeepMDP / DBC (thesis §4.3): the SAC encoder of model/sac.yaml, its concatenated embeddings "fed into the
# projection layer" (dense + LayerNorm + tanh) -> a deterministic latent that the actor and critics read.
defaults:
  - sac
  - _self_
latent_dim: 128     # Table A.2's latent size (MVDeepMDP's), for a like-for-like comparison
