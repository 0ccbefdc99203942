# DBC (Zhang et al. 2021; components/dbc.py): bisimulation loss (coefficient 0.5, DBC's) + Gaussian latent
# transition NLL on the detached next latent + reward MSE, AdamW(3e-4, wd 0.01) over encoder + models;
# SAC (loss/sac.yaml, Table A.1) with the same gamma in the bisimulation metric.
defaults:
  - sac
  - _self_
_target_: peginsert.components.dbc.make_dbc_updater
hidden: [512, 512]         # transition and reward models (as MVDeepMDP's, Table A.2)
bisim_coef: 0.5
min_std: 1.0e-4            # DBC's transition sigma floor
representation_lr: 3.0e-4
weight_decay: 0.01
metric_form: paper         # eq. 4's norms; `code`: DBC's released code, per latent dimension (components/dbc.py)
