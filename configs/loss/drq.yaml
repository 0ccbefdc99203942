# DrQ (Kostrikov et al. 2020): SAC (loss/sac.yaml, Table A.1) on randomly shifted sampled batches
# (components/augmented_sac.py). K = M = 2 as in the paper: target Q averaged over K shifted next
# observations, Q loss averaged over M shifted observations. The paper found K = M = 2 better than
# K = M = 1 at a modest cost; each extra copy adds one encoder pass with and one without gradient.
defaults:
  - sac
  - _self_
_target_: peginsert.components.augmented_sac.make_drq_updater
target_augmentations: 2    # K
critic_augmentations: 2    # M
pad: null                  # null: 4 px at 64 px, scaled with the frame side (shift_pad_for)
pad_at_64: 4
