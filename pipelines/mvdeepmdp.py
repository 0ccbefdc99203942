"""The declarative `mvdeepmdp` pipeline (thesis chapter 4, Algorithm 7): the SAC pipeline's env,
collector, frame-once prioritized buffer, learner loop, checkpoints, evaluation and report, with the
MVDeepMDP representation (components/mvdeepmdp.py) and its ELBO + SAC-on-z_joint updater
(components/elbo_loss.py) in place of the SAC modules.

Config groups (configs/): `model` (mvdeepmdp / mvdeepmdp_cpu: `make_mvdeepmdp` keyword arguments),
`loss` (elbo: `make_mvdeepmdp_updater`), `fusion` (gpoe | poe | moe | naive: the fusion class and its
kwargs; latent/embedding sizes and the modality count are filled in here), `ablation` (none |
no_reward | no_views | no_joint_gpoe, §4.5) and `state_processing` (independent | concat | symlog,
§4.6: a `StateGrouping` TorchRL transform on the env side; the model's state keys follow it).

    python scripts/train.py pipeline=mvdeepmdp_cpu fusion=poe seed=1
    python scripts/train.py -m pipeline=mvdeepmdp fusion=gpoe,poe,moe,naive seed=0,1,2

Outputs are those of the SAC pipeline (`pipelines/sac.py`): logs/, checkpoints/last.pt (modules
`model` = the MVDeepMDP, `sac` = the SACLoss on z_joint; the four optimizers), history.json,
eval.csv/.md/.png, summary.json, report.md. `load_policy` rebuilds the evaluation policy from a
checkpoint (used by pipelines/transfer.py and scripts/dump_latents.py).
"""

from __future__ import annotations

from pathlib import Path

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torch import nn

from peginsert.components.mvdeepmdp import MVDeepMDP
from peginsert.components.offpolicy_update import OffPolicyUpdater
from peginsert.components.transforms import StateGrouping
from peginsert.envs.mdp import STATE_KEYS
from peginsert.pipelines.checkpoint import load_checkpoint
from peginsert.pipelines.collection import make_collector
from peginsert.pipelines.env_factory import EvalPolicy, eval_transform
from peginsert.pipelines.env_factory import make_env_factory as shared_env_factory
from peginsert.pipelines.loggers import RunLoggers
from peginsert.pipelines.offpolicy import OffPolicyLoop
from peginsert.pipelines.sac import resumed_episode_log, run_and_report, seed_everything

__all__ = ["EvalPolicy", "build", "build_agent", "load_policy", "make_env_factory", "make_state_transform",
           "train"]


# --- env side -----------------------------------------------------------------------------------------
def make_state_transform(cfg: DictConfig, *, del_keys: bool = True) -> StateGrouping | None:
    """The §4.6 state processing of `cfg.state_processing` (None for "independent": no transform).
    `del_keys=False` keeps pose/twist/wrench next to `state` (policy-side use on raw env tensordicts)."""
    sp = cfg.get("state_processing") or {"mode": "independent"}
    mode = str(sp["mode"])
    if mode == "independent":
        return None
    return StateGrouping(mode, in_keys=STATE_KEYS, out_key="state", del_keys=del_keys)


def make_env_factory(cfg: DictConfig, *, seed: int | None = None, episode_log: list[dict] | None = None):
    """(env factory, make_env kwargs): the shared training env with the §4.6 state processing appended."""
    sp = cfg.get("state_processing") or {"mode": "independent"}
    mode = str(sp["mode"])
    extra = [] if mode == "independent" else [{"_target_": "peginsert.components.transforms.StateGrouping",
                                               "mode": mode, "in_keys": list(STATE_KEYS), "out_key": "state"}]
    return shared_env_factory(cfg, extra, seed=seed, episode_log=episode_log)


# --- model + updater ----------------------------------------------------------------------------------
def build_agent(cfg: DictConfig, observation_spec, action_spec) -> tuple[MVDeepMDP, OffPolicyUpdater]:
    """The MVDeepMDP (model + fusion + ablation groups) and its updater (loss + ablation groups)."""
    ablation = cfg.get("ablation") or {}
    no_joint_gpoe = bool(ablation.get("no_joint_gpoe", False))
    model_cfg = cfg.model
    num_modalities = len(model_cfg.image_keys) + len(model_cfg.state_keys)
    fusion = instantiate(cfg.fusion.module)(latent_dim=int(model_cfg.latent_dim),
                                            embedding_dim=int(model_cfg.embedding_dim),
                                            num_modalities=num_modalities)
    model = instantiate(model_cfg)(observation_spec, action_spec, fusion=fusion,
                                   joint_transition="feedforward" if no_joint_gpoe else "fusion")
    updater = instantiate(cfg.loss)(model, action_spec, no_reward=bool(ablation.get("no_reward", False)),
                                    no_views=bool(ablation.get("no_views", False)), no_joint_gpoe=no_joint_gpoe,
                                    detach_next_posterior=bool(ablation.get("detach_next_posterior", False)))
    return model, updater


def checkpointed_modules(model: MVDeepMDP, updater: OffPolicyUpdater) -> dict[str, nn.Module]:
    """What a checkpoint holds: the representation and the SAC loss (actor, critics, targets, alpha)."""
    return {"model": model, "sac": updater.loss}


# --- pipeline -----------------------------------------------------------------------------------------
def build(cfg: DictConfig, run_dir: Path):
    """(model, updater, learner loop, env kwargs) from `cfg`; the loop holds collector and buffer."""
    torch.set_num_threads(int(cfg.threads))
    seed_everything(int(cfg.seed))
    env_factory, env_kwargs = make_env_factory(cfg, episode_log=resumed_episode_log(cfg, run_dir))
    probe = env_factory()
    model, updater = build_agent(cfg, probe.observation_spec, probe.action_spec)
    probe.close()
    buffer = instantiate(cfg.buffer)
    loggers = RunLoggers(run_dir, exp_name=str(cfg.pipeline.name), backends=list(cfg.logger.backends))
    collector = make_collector(env_factory, updater.policy, **OmegaConf.to_container(cfg.collector, resolve=True))
    collector.set_seed(int(cfg.seed))
    loop = OffPolicyLoop(collector=collector, buffer=buffer, updater=updater,
                         modules=checkpointed_modules(model, updater), loggers=loggers, run_dir=run_dir,
                         config=OmegaConf.to_container(cfg, resolve=True), progress=bool(cfg.progress),
                         **OmegaConf.to_container(cfg.train, resolve=True))
    return model, updater, loop, env_kwargs


def train(cfg: DictConfig, run_dir: str | Path) -> dict:
    """Train, checkpoint, evaluate on the test cases and write the report; returns the summary."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    _, updater, loop, env_kwargs = build(cfg, run_dir)
    with loop:  # the actors run from here on: shut them down whatever raises before loop.run() does
        policy = EvalPolicy(updater.policy, eval_transform(cfg, [make_state_transform(cfg, del_keys=False)]))
        return run_and_report(cfg, run_dir, loop, policy, env_kwargs)

def load_policy(cfg: DictConfig, checkpoint: str | Path, observation_spec=None, action_spec=None):
    """(EvalPolicy, model) of a trained run: rebuild from `cfg`, restore `checkpoint` (no RNG restore).
    Specs default to those of the training env (one probe env is built)."""
    if observation_spec is None or action_spec is None:
        probe = make_env_factory(cfg)[0]()
        observation_spec, action_spec = probe.observation_spec, probe.action_spec
        probe.close()
    model, updater = build_agent(cfg, observation_spec, action_spec)
    load_checkpoint(checkpoint, modules=checkpointed_modules(model, updater), optimizers={}, restore_rng=False)
    policy = EvalPolicy(updater.policy, eval_transform(cfg, [make_state_transform(cfg, del_keys=False)]))
    policy.eval()
    return policy, model
