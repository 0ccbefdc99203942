# SVEA (Hansen et al. 2021): DrQ's shift on the sampled batch, then the critic loss
#   svea_alpha * L_Q(shifted) + svea_beta * L_Q(random conv of shifted), target from the shifted clean
# next observation only; actor and temperature on the shifted clean observation (augmented_sac.py).
# alpha = beta = 0.5 are the paper's values. SAC part: loss/sac.yaml (Table A.1).
defaults:
  - sac
  - _self_
_target_: peginsert.components.augmented_sac.make_svea_updater
svea_alpha: 0.5
svea_beta: 0.5
pad: null                  # null: 4 px at 64 px, scaled with the frame side (shift_pad_for)
pad_at_64: 4
