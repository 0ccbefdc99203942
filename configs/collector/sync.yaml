# One env stepped in the learner's process: deterministic, for debugging and tests.
mode: sync
num_actors: 1
frames_per_batch: 10
init_random_frames: 400
