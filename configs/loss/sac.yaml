# Table A.1: SACLoss + TD(0) + SoftUpdate + Adam, encode-once updater (components/sac.py).
_target_: peginsert.components.sac.make_sac_updater
_partial_: true          # called with the SAC modules
gamma: 0.95
tau: 0.01
alpha_init: 0.01
target_entropy: null     # null: -dim(A) / 2
lr: 3.0e-4
alpha_lr: 3.0e-4
alpha_betas: [0.5, 0.999]
actor_update_every: 2
max_grad_norm: null
