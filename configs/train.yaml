# python scripts/train.py pipeline=sac_cpu env.part=part1 seed=0        (one run)
# python scripts/train.py -m pipeline=sac_state seed=0,1,2,3,4          (a sweep; then scripts/report.py)
# python scripts/train.py -m pipeline=mvdeepmdp fusion=gpoe,poe,moe,naive seed=0,1,2  (then scripts/fusion_report.py)
defaults:
  - _self_              # first: the groups and the pipeline preset below override these values
  - env: train
  - uncertainty: thesis   # thesis|realistic|hard: hidden placement error and sensor noise
  - model: sac_cpu
  - loss: sac
  - buffer: prioritized
  - collector: apex
  - logger: default
  - eval: default
  - train: default
  - fusion: gpoe               # MVDeepMDP groups (the SAC pipelines ignore them):
  - ablation: none             #   fusion=gpoe|poe|moe|naive, ablation=none|no_reward|no_views|no_joint_gpoe,
  - state_processing: independent  # state_processing=independent|concat|symlog
  - pipeline: sac_cpu   # a preset: selects model/buffer options and sets env/train values

seed: 0
env_transforms: []  # TorchRL transforms on the training env (_target_ + args); eval applies them too
threads: 1          # torch threads of the learner (the actor process steps the env on the other core)
progress: true
resume: null        # a checkpoint path, or "auto": this run directory's checkpoints/last.pt if present
init_from: null     # another run's checkpoint: start from its weights and optimizer states (fine-tuning, scripts/adapt.py)
init_buffer: false  # with init_from: start from its replay buffer too (it must hold one: train.save_buffer=true)
init_buffer_fraction: null  # with init_from, instead: that buffer kept apart, this share of every batch (RLPD: 0.5)
report:
  baselines_dir: outputs/baselines/part1_pcb1   # eval.csv files of `make baselines`, shown next to the agent

hydra:
  run:
    dir: outputs/train/${pipeline.name}/${env.part}/seed${seed}_${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${pipeline.name}_seed${seed}_${hydra.job.num}
  job:
    chdir: false
