# §4.5 ablation 2: only the joint objectives (eq. 4.19).
name: no_views
no_reward: false
no_views: true
no_joint_gpoe: false
detach_next_posterior: false
