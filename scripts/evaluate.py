"""Evaluate a policy (the scripted baselines of thesis §3.5.5) over the test cases of Table 3.2.

    python scripts/evaluate.py policy=spiral_search env.part=part1 env.board=pcb1 eval.trials=100
    python scripts/evaluate.py policy=straight_down eval.test_cases=[1,4] hydra.run.dir=DIR
    python scripts/evaluate.py -m policy=straight_down,random_search,spiral_search hydra.sweep.dir=DIR
    python scripts/report_baselines.py DIR        # one comparison table + figure of the sweep

Writes eval.csv, eval.md and eval.png into the hydra run directory and prints the table.
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from peginsert.pipelines.evaluation import (
    baseline_kwargs_from_env,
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
    policy_cfg = cfg.policy

    def policy_factory(env):
        # A fresh policy per env; limits and stiffness from the env unless the config sets them.
        extra = {k: v for k, v in baseline_kwargs_from_env(env).items() if k not in policy_cfg}
        policy = instantiate(policy_cfg, **extra)
        return policy() if callable(policy) and not hasattr(policy, "forward") else policy

    rows = evaluate(policy_factory, parts=parts, boards=boards, test_cases=list(cfg.eval.test_cases),
                    trials=int(cfg.eval.trials), seed=int(cfg.eval.seed), env_kwargs=env_kwargs,
                    method_name=method, progress=bool(cfg.eval.get("progress", True)))
    write_csv(rows, f"{out_dir}/eval.csv")
    write_markdown_table(rows, f"{out_dir}/eval.md")
    plot_test_cases(rows, f"{out_dir}/eval.png")
    print(markdown_table(rows))
    print(f"wrote {out_dir}/eval.csv, eval.md, eval.png")


if __name__ == "__main__":
    main()
