"""Evaluate a policy (the scripted baselines of thesis §3.5.5) over the test cases of Table 3.2.

    python scripts/evaluate.py policy=spiral_search env.part=part1 env.board=pcb1 eval.trials=100
    python scripts/evaluate.py policy=straight_down eval.test_cases=[1,4] hydra.run.dir=DIR
    python scripts/evaluate.py -m policy=straight_down,random_search,spiral_search hydra.sweep.dir=DIR
    python scripts/evaluate.py policy=spiral_search eval.workers=2 eval.record_video=true   # 2 processes, videos/
    python scripts/report_baselines.py DIR        # one comparison table + figure of the sweep

Writes eval.csv, eval.md and eval.png (and with eval.record_video=true one video per test case under
videos/) into the hydra run directory and prints the table. eval.workers=N runs the trials in N
processes; the rows are the same as with 1.
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from peginsert.pipelines.evaluation import (
    InstantiatePolicyFactory,
    evaluate,
    markdown_table,
    plot_test_cases,
    write_csv,
    write_markdown_table,
)


@hydra.main(config_path="../configs", config_name="evaluate", version_base=None)
def main(cfg: DictConfig) -> None:
    hydra_cfg = HydraConfig.get()
    out_dir = hydra_cfg.runtime.output_dir
    method = cfg.method_name or hydra_cfg.runtime.choices.get("policy") or "policy"
    env_kwargs = OmegaConf.to_container(cfg.env, resolve=True)
    part, board = env_kwargs.pop("part"), env_kwargs.pop("board")
    parts = list(cfg.eval.parts) if cfg.eval.parts is not None else [part]
    boards = list(cfg.eval.boards) if cfg.eval.boards is not None else [board]
    # A fresh policy per env; limits and stiffness from the env unless the config sets them. Picklable,
    # so that eval.workers > 1 can build it in the worker processes.
    policy_factory = InstantiatePolicyFactory(cfg.policy)
    rows = evaluate(policy_factory, parts=parts, boards=boards, test_cases=list(cfg.eval.test_cases),
                    trials=int(cfg.eval.trials), seed=int(cfg.eval.seed), env_kwargs=env_kwargs,
                    method_name=method, progress=bool(cfg.eval.get("progress", True)),
                    workers=int(cfg.eval.get("workers", 1)),
                    record_video_dir=f"{out_dir}/videos" if cfg.eval.get("record_video", False) else None)
    write_csv(rows, f"{out_dir}/eval.csv")
    write_markdown_table(rows, f"{out_dir}/eval.md")
    plot_test_cases(rows, f"{out_dir}/eval.png")
    print(markdown_table(rows))
    print(f"wrote {out_dir}/eval.csv, eval.md, eval.png")


if __name__ == "__main__":
    main()
