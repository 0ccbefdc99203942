# Thesis §4.1.4 / Table A.2 / Algorithm 7: negative ELBO (eq. 4.12-4.14, beta 1) on Phi with
# AdamW(3e-4, wd 0.01), SAC on z_joint (Adam 3e-4; temperature betas 0.5, 0.999; gamma 0.95,
# tau 0.01, initial temperature 0.01, target entropy -dim(A)/2, actor every 2nd update).
# The ablation switches (no_reward, no_views, no_joint_gpoe, detach_next_posterior) come from the
# `ablation` group; the ELBO differentiates both arguments of its KLs unless ablation=stop_gradient.
_target_: peginsert.components.elbo_loss.make_mvdeepmdp_updater
_partial_: true            # called with the model and the env's action spec
z_key: z_joint
sample_latent: true        # SAC reads a sample of q(z_joint | X) (Alg. 7 line 4); false: its mean (a probe, not the thesis)
beta: 1.0
lr: 3.0e-4
weight_decay: 0.01
sac_lr: 3.0e-4
alpha_lr: 3.0e-4
alpha_betas: [0.5, 0.999]
gamma: 0.95
tau: 0.01
alpha_init: 0.01
target_entropy: null       # null: -dim(A) / 2
hidden: [512, 512]         # actor / critic MLPs on z_joint
actor_update_every: 2
critic_trains_representation: true
max_grad_norm: null
log_std_mapping: softclamp # as the SAC presets: the tanh mapping starts at sigma 0.007 (no exploration)
kl_balance: null           # null: the KL as written (both arguments); alpha in [0, 1]: DreamerV2 KL balancing
detach_next_fusion_weights: false  # true: the joint KL does not train the next-step gPoE weights (no effect without gPoE)
