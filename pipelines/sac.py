"""The declarative `sac` pipeline: env + model + loss + buffer + collector + logger + evaluation.

It also runs the representation learners that are plug-ins of SAC's updater (thesis §4.3): the `loss`
group picks the factory (`drq`, `svea`, `pad`, `deepmdp`, `dbc`; components/augmented_sac.py, pad.py,
deepmdp.py, dbc.py), called with the SAC modules as `loss/sac.yaml`'s is.

Every object comes from its config group (`_target_` + `_partial_`); shapes come from the env specs
at run time. Outputs go to the run directory: `logs/` (TorchRL CSV + TensorBoard), `checkpoints/`,
`history.json` (the learning curve), `eval.csv`/`eval.md`/`eval.png` (all 7 test cases) and
`report.md` (with the baselines' rows when `report.baselines_dir` holds their eval.csv files).

Why not TorchRL's `trainers.algorithms.sac` trainer: it builds SACLoss over the plain composition
(each network re-encodes the images: 4x the encoder cost, and actor gradients reach the encoder), and
it has no hook for the frame-once prioritized buffer or Ape-X weight pushes every 10 env steps. The
pieces it would configure (SACLoss, SoftUpdate, collectors, PER, loggers) are used here directly.
"""

from __future__ import annotations

import csv
import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from peginsert.pipelines.checkpoint import load_checkpoint, read_checkpoint_extra
from peginsert.pipelines.collection import make_collector
from peginsert.pipelines.env_factory import (
    EvalPolicy,
    cell_env_kwargs,
    episode_z_init,
    eval_transform,
    make_env_factory,
)
from peginsert.pipelines.evaluation import (
    ConstantPolicyFactory,
    evaluate,
    plot_test_cases,
    write_csv,
    write_markdown_table,
)
from peginsert.pipelines.loggers import RunLoggers
from peginsert.pipelines.offpolicy import OffPolicyLoop, last_checkpoint_path
from peginsert.pipelines.report import write_run_report


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def build(cfg: DictConfig, run_dir: Path):
    """Env factory, SAC modules, updater, buffer, collector and learner loop from `cfg`."""
    torch.set_num_threads(int(cfg.threads))
    seed_everything(int(cfg.seed))
    env_factory, env_kwargs = make_env_factory(cfg, episode_log=resumed_episode_log(cfg, run_dir))
    probe = env_factory()
    modules = instantiate(cfg.model)(probe.observation_spec, probe.action_spec)
    probe.close()
    updater = instantiate(cfg.loss)(modules)
    buffer = instantiate(cfg.buffer)
    loggers = RunLoggers(run_dir, exp_name=str(cfg.pipeline.name), backends=list(cfg.logger.backends))
    collector = make_collector(env_factory, modules.policy, **OmegaConf.to_container(cfg.collector, resolve=True))
    collector.set_seed(int(cfg.seed))
    loop = OffPolicyLoop(collector=collector, buffer=buffer, updater=updater,
                         modules=checkpointed_modules(modules, updater), loggers=loggers,
                         run_dir=run_dir, config=OmegaConf.to_container(cfg, resolve=True),
                         progress=bool(cfg.progress), **OmegaConf.to_container(cfg.train, resolve=True))
    return modules, loop, env_kwargs


def final_evaluation(cfg: DictConfig, policy, env_kwargs: dict[str, Any], run_dir: Path) -> list[dict]:
    """The harness of scripts/evaluate.py on the trained policy (deterministic actions), with
    `eval.workers` processes; `eval.record_video` writes trial 0 of each case to `videos/`."""
    eval_env = cell_env_kwargs(env_kwargs)
    policy.eval()
    rows = evaluate(ConstantPolicyFactory(policy), parts=list(cfg.eval.parts or [env_kwargs["part"]]),
                    boards=list(cfg.eval.boards or [env_kwargs.get("board")]),
                    test_cases=list(cfg.eval.test_cases), trials=int(cfg.eval.trials), seed=int(cfg.eval.seed),
                    env_kwargs=eval_env, method_name=str(cfg.pipeline.name), progress=bool(cfg.progress),
                    workers=int(cfg.eval.get("workers", 1)),
                    record_video_dir=run_dir / "videos" if cfg.eval.get("record_video", False) else None)
    write_csv(rows, run_dir / "eval.csv")
    write_markdown_table(rows, run_dir / "eval.md")
    plot_test_cases(rows, run_dir / "eval.png")
    return rows


def resume_checkpoint(cfg: DictConfig, run_dir: Path) -> Path | None:
    """The checkpoint that `cfg.resume` asks for: `auto` the run's last one if it exists, a path that path."""
    if not cfg.resume:
        return None
    path = last_checkpoint_path(run_dir) if cfg.resume == "auto" else Path(cfg.resume)
    return path if path.exists() or cfg.resume != "auto" else None


def resumed_episode_log(cfg: DictConfig, run_dir: Path) -> list[dict] | None:
    """The finished training episodes of the checkpoint this run resumes (None for a fresh run): the env
    factory needs them before the actors start, to continue the z_init curriculum."""
    path = resume_checkpoint(cfg, run_dir)
    return None if path is None else list(read_checkpoint_extra(path).get("episode_log", []))


def run_and_report(cfg: DictConfig, run_dir: Path, loop: OffPolicyLoop, policy, env_kwargs: dict[str, Any]) -> dict:
    """Resume if asked, run the learner loop, evaluate `policy` on the test cases and write the report.
    The resume happens inside `loop.run()`, so a failing one shuts the actors down too. `init_from` (a
    checkpoint of another run: fine-tuning) sets the starting weights when there is nothing to resume, and with
    `init_buffer` its replay buffer (configs of runs older than that key lack it: false); `init_buffer_fraction`
    keeps that buffer apart instead, a fixed share of every batch (`OffPolicyLoop.mix_in_buffer`)."""
    resume_from = resume_checkpoint(cfg, run_dir)
    init_from = cfg.get("init_from")
    fraction = cfg.get("init_buffer_fraction")
    if fraction is not None:  # the source buffer is never in this run's checkpoints: mixed in on a resume too
        if not init_from or cfg.get("init_buffer", False):
            raise ValueError(f"init_buffer_fraction={fraction} mixes init_from's replay buffer into every batch: "
                             f"it needs init_from (got {init_from!r}) and excludes init_buffer=true")
        loop.mix_in_buffer(init_from, instantiate(cfg.buffer), float(fraction))
    if resume_from is None and init_from:
        loop.initialize_from(init_from, with_buffer=bool(cfg.get("init_buffer", False)))
    summary = loop.run(resume_from=resume_from)
    (run_dir / "history.json").write_text(json.dumps(loop.history))
    curriculum = cfg.env.get("curriculum")
    write_episode_log(loop.episode_log, run_dir / "episodes.csv",
                      OmegaConf.to_container(curriculum) if isinstance(curriculum, DictConfig) else curriculum)
    rows = final_evaluation(cfg, policy, env_kwargs, run_dir) if cfg.eval.trials > 0 else []
    summary = {k: float(v) for k, v in summary.items()}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    write_run_report(run_dir, name=str(cfg.pipeline.name), history=loop.history, rows=rows, summary=summary,
                     baselines_dir=cfg.report.baselines_dir)
    return summary


def write_episode_log(episodes: list[dict], path: Path, curriculum: bool | dict | None = None) -> Path:
    """`episodes.csv`: one row per finished training episode (episode, env_steps, success), and with a
    `curriculum` (the training env's `make_env` value) the z_init (mm) each episode started at."""
    z_init = episode_z_init(curriculum, episodes)
    rows = [dict(e, z_init_mm=z) for e, z in zip(episodes, z_init)] if z_init else episodes
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["episode", "env_steps", "success", *(["z_init_mm"] if z_init else [])])
        writer.writeheader()
        writer.writerows(rows)
    return path


def train(cfg: DictConfig, run_dir: str | Path) -> dict:
    """Train, checkpoint, evaluate on the test cases and write the report; returns the summary."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    modules, loop, env_kwargs = build(cfg, run_dir)
    with loop:  # the actors run from here on: shut them down whatever raises before loop.run() does
        return run_and_report(cfg, run_dir, loop, EvalPolicy(modules.policy, eval_transform(cfg)), env_kwargs)


def load_agent(cfg: DictConfig, checkpoint: str | Path):
    """(SAC modules, updater) of a trained run (`cfg` as saved with it), weights restored (no RNG restore)."""
    probe = make_env_factory(cfg)[0]()
    modules = instantiate(cfg.model)(probe.observation_spec, probe.action_spec)
    probe.close()
    updater = instantiate(cfg.loss)(modules)
    load_checkpoint(checkpoint, modules=checkpointed_modules(modules, updater), optimizers={}, restore_rng=False)
    return modules, updater


def load_policy(cfg: DictConfig, checkpoint: str | Path) -> EvalPolicy:
    """The deterministic evaluation policy of a trained SAC run (`cfg` as saved with it)."""
    modules, _ = load_agent(cfg, checkpoint)
    policy = EvalPolicy(modules.policy, eval_transform(cfg))
    policy.eval()
    return policy


def checkpointed_modules(modules, updater) -> dict:
    """What a SAC checkpoint holds: the loss (actor, critics, targets, log-alpha), the encoder and each
    representation objective's loss module under its name (PAD, DeepMDP, DBC heads; none for SAC, DrQ, SVEA)."""
    saved = {"loss": updater.loss}
    if modules.encoder is not None:
        saved["encoder"] = modules.encoder
    saved.update({o.name: o.loss for o in getattr(updater, "objectives", ())})
    return saved
