# Ape-X (§3.5.1) on a Ray cluster: remote actors push rollouts of 10 transitions; after the learner has
# consumed an actor's rollout, that actor gets the learner's current weights before its next one.
# One machine: `collector=ray` starts a local Ray instance. Several: `ray start --head` on one,
# `ray start --address=HEAD:6379` on the others, then `collector=ray collector.address=auto` (README).
mode: ray
num_actors: 2
frames_per_batch: 10
init_random_frames: 400
address: null          # null: a Ray instance on this machine; "auto" / "HEAD_HOST:6379": the cluster of `ray start`
num_cpus: null         # CPUs of the Ray instance started here when address is null (null: all)
weight_sync_timeout_s: 600  # the actors may take this long to join the weight sync (TorchRL's own: 60 s)
actor_resources:       # ray.remote options of each actor
  num_cpus: 1
  num_gpus: 0
