# Product of experts (thesis eq. 4.2/4.3, §4.4): gPoE with equal weights, no prior expert.
name: poe
module:
  _target_: peginsert.components.fusion.PoE
  _partial_: true
  prior_expert: false
