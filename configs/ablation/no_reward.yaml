# §4.5 ablation 1: no reward prediction (only eq. 4.12).
name: no_reward
no_reward: true
no_views: false
no_joint_gpoe: false
detach_next_posterior: false
