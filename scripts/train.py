"""Train a pipeline: `python scripts/train.py pipeline=sac_cpu env.part=part1 seed=0`.

Sweeps: `python scripts/train.py -m pipeline=sac_state seed=0,1,2,3,4`, then
`python scripts/report.py multirun/train/<date>` for learning curves and test-case tables.

SIGTERM (e.g. a preempted cluster job) and Ctrl-C save `checkpoints/last.pt`, stop the actors and exit
with 128 + the signal number (143, 130); the same command with `resume=auto` continues the run.
"""

from __future__ import annotations

import os
import shlex
import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import get_method
from omegaconf import DictConfig

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported by the env


def resume_command(run_dir: str) -> str:
    """This run's command line with `resume=auto` in this run directory."""
    kept = [o for o in HydraConfig.get().overrides.task
            if not o.startswith(("resume=", "hydra.run.dir="))]
    return shlex.join(["python", "scripts/train.py", *kept, "resume=auto", f"hydra.run.dir={run_dir}"])


@hydra.main(config_path="../configs", config_name="train", version_base=None)
def main(cfg: DictConfig) -> None:
    from peginsert.pipelines.offpolicy import TrainingInterrupted

    train = get_method(cfg.pipeline.entry)  # e.g. peginsert.pipelines.sac.train
    run_dir = HydraConfig.get().runtime.output_dir
    try:
        summary = train(cfg, run_dir)
    except TrainingInterrupted as stop:
        hint = f"; continue with: {resume_command(run_dir)}" if stop.checkpoint is not None else ""
        print(f"train.py: {stop}{hint}", file=sys.stderr, flush=True)
        sys.exit(stop.exit_code)  # SystemExit passes through Hydra's job runner
    print({k: round(v, 3) for k, v in summary.items()})


if __name__ == "__main__":
    main()
