# Generalized product of experts (thesis eq. 4.5/4.6): weights from a 2x1024 net over the modality
# embeddings, softmax across modalities per latent dimension. The joint transition uses a fresh
# instance of the same class (its own weight net, §4.1.3).
name: gpoe
module:
  _target_: peginsert.components.fusion.GPoE
  _partial_: true          # latent_dim, embedding_dim and num_modalities come from the model
  hidden_dim: 1024
  num_layers: 2
  weight_input: joint
