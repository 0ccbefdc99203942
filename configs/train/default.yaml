total_env_steps: 30000
max_episodes: null                 # stop after this many episodes too, whichever comes first (fine-tuning: 100)
stop_after_successes: null         # or stop once this many episodes in a row succeeded (fine-tuning to 100 %)
learning_starts: 400               # thesis: learning starts at 400 samples
updates_per_batch: 10              # gradient updates per 10-transition rollout
log_every_env_steps: 500
checkpoint_every_env_steps: 5000
save_buffer: false                 # true: the replay buffer is checkpointed too (resume with its data)
success_window: 50                 # episodes in the rolling training success rate
