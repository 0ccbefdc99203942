"""Train a pipeline: `python scripts/train.py pipeline=sac_cpu env.part=part1 seed=0`.

Sweeps: `python scripts/train.py -m pipeline=sac_state seed=0,1,2,3,4`, then
`python scripts/report.py multirun/train/<date>` for learning curves and test-case tables.
"""

from __future__ import annotations

import os

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import get_method
from omegaconf import DictConfig

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env


@hydra.main(config_path="../configs", config_name="train", version_base=None)
def main(cfg: DictConfig) -> None:
    train = get_method(cfg.pipeline.entry)  # e.g. peginsert.pipelines.sac.train
    summary = train(cfg, HydraConfig.get().runtime.output_dir)
    print({k: round(v, 3) for k, v in summary.items()})


if __name__ == "__main__":
    main()
