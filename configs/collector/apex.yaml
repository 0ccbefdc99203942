# Ape-X (§3.5.1): actor process(es) push rollouts of 10 transitions; weights pushed after every batch.
mode: async
num_actors: 1
frames_per_batch: 10
init_random_frames: 400
