# PAD (Hansen et al. 2021; components/pad.py): inverse-dynamics head (2 x 512 ReLU) on the shared encoder's
# camera embeddings at t and t+1, L_ID = ||ahat - a||^2, trained jointly with SAC (loss/sac.yaml, Table A.1)
# on DrQ-shifted batches (PAD's training crops). Its optimizer owns the encoder: Adam 3e-4 (weight_decay 0),
# the encoder optimizer SAC has. Test-time adaptation: peginsert.components.pad.adapt_encoder (steps = env
# steps of the deployment; no reward read).
defaults:
  - sac
  - _self_
_target_: peginsert.components.pad.make_pad_updater
id_keys: null              # null: the camera modalities (the pose would give the action away)
hidden: [512, 512]
coef: 1.0
representation_lr: 3.0e-4
weight_decay: 0.0
pad: null                  # the shift: null = 4 px at 64 px, scaled with the frame side
pad_at_64: 4
