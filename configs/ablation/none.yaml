# The full MVDeepMDP objective (eq. 4.14) with the gPoE (fusion) joint transition.
name: none
no_reward: false
no_views: false
no_joint_gpoe: false
detach_next_posterior: false
