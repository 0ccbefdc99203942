# §4.5 ablation 3: feed-forward joint transition p(z_{t+1}^joint | z_t^joint, a_t) (eq. 4.20).
name: no_joint_gpoe
no_reward: false
no_views: false
no_joint_gpoe: true
detach_next_posterior: false
