# Uniform mixture of experts (thesis eq. 4.15, MMVAE): the ELBO switches to the per-expert objective.
name: moe
module:
  _target_: peginsert.components.fusion.MoE
  _partial_: true
