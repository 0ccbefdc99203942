# python scripts/evaluate.py policy=spiral_search env.part=part1 env.board=pcb1 eval.trials=100
# python scripts/evaluate.py -m policy=straight_down,random_search,spiral_search   (then scripts/report_baselines.py)
defaults:
  - env: insertion
  - uncertainty: thesis   # thesis|realistic|hard
  - policy: spiral_search
  - eval: default
  - _self_

method_name: null  # null: the policy config's name

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/evaluate_multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.runtime.choices.policy}
  job:
    chdir: false
