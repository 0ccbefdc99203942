# DeepMDP (Gelada et al. 2019; components/deepmdp.py): L = |r - Rbar(z, a)| + ||z' - Pbar(z, a)||_2 on the
# projection layer's latent, stepped by AdamW(3e-4, wd 0.01) over encoder + models (the representation
# optimizer of Table A.2, as MVDeepMDP's), after SAC's critic (loss/sac.yaml, Table A.1).
defaults:
  - sac
  - _self_
_target_: peginsert.components.deepmdp.make_deepmdp_updater
hidden: [512, 512]         # transition and reward models (as MVDeepMDP's, Table A.2)
reward_coef: 1.0
transition_coef: 1.0
detach_next_latent: false   # true: sg(phi(s')) in the transition term (DBC's code's DeepMDP baseline)
representation_lr: 3.0e-4
weight_decay: 0.01
