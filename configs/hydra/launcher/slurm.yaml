# @package hydra.launcher
# Sweeps on a SLURM cluster through hydra-submitit-launcher (`pip install -e '.[dev]'`): one job per point,
# each a normal scripts/train.py (or scripts/evaluate.py) run in hydra.sweep.dir/<subdir>, e.g.
#   python scripts/train.py -m hydra/launcher=slurm hydra.launcher.partition=cpu pipeline=sac_state seed=0,1,2,3,4
# The defaults below fit the presets' needs: a learner thread and one Ape-X actor process (2 CPUs), 16 GB,
# 4 h (sac_cpu 20k env steps takes ~40 min on 2 idle cores). Anything else of sbatch: hydra.launcher.* keys
# (partition, account, qos, gres, constraint, additional_parameters={...}; see the plugin's SlurmQueueConf).
defaults:
  - submitit_slurm

timeout_min: 240
cpus_per_task: 2
mem_gb: 16
nodes: 1
tasks_per_node: 1
gpus_per_node: null   # e.g. 1 with device=cuda presets
# SLURM sends SIGTERM at the time limit or on preemption: the learner loop saves checkpoints/last.pt and
# exits 143; rerun the same sweep point with resume=auto (same hydra.sweep.dir) to continue it.
signal_delay_s: 120
max_num_timeout: 0
array_parallelism: 64
