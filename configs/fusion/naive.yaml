# Naive mean of the unimodal Gaussians (thesis eq. 4.16-4.18).
name: naive
module:
  _target_: peginsert.components.fusion.NaiveMean
  _partial_: true
