# Not in the thesis: the full objective with a stop-gradient on the next-step posterior of every KL (the
# DBC / SPR target convention). Eq. 4.12-4.14 and Algorithm 7 have none; kept to measure what it changes
# (without the KL's pull on the posterior, encoder stds can fall to their floor and PoE becomes the mean).
name: stop_gradient
no_reward: false
no_views: false
no_joint_gpoe: false
detach_next_posterior: true
