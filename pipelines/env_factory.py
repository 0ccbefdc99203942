"""Training envs with their TorchRL transforms, and the matching policy wrapper for plain envs.

`cfg.env` holds the `make_env` keyword arguments and `cfg.env_transforms` a list of TorchRL
transform configs (`_target_` + arguments), e.g. the thesis preset's `ImageDownsample(factor=8,
size=128)` on 512 x 1024 frames. The factory is a module-level partial, so it pickles into the Ape-X
actor processes. The evaluation harness builds plain envs; `EvalPolicy` applies the same transforms
to their tensordicts before the policy, so a trained policy sees what it saw in training.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Mapping, Sequence
from typing import Any

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, set_interaction_type
from torch import nn

from peginsert.envs import make_env
from peginsert.envs.mdp import ZInitCurriculum
from peginsert.envs.uncertainty import UNCERTAINTY_FIELDS

log = logging.getLogger(__name__)


def make_transforms(transform_cfgs: Sequence[Mapping[str, Any]], extra: Sequence[nn.Module | None] = ()):
    """A TorchRL Compose of the configured transforms (+ `extra` modules), or None when there are none."""
    from torchrl.envs import Compose

    transforms = [instantiate(dict(t)) for t in transform_cfgs] + [t for t in extra if t is not None]
    return Compose(*transforms) if transforms else None


def transformed_env(env_kwargs: Mapping[str, Any], transform_cfgs: Sequence[Mapping[str, Any]], **kwargs):
    """`make_env(**env_kwargs, **kwargs)` wrapped in the configured transforms."""
    env = make_env(**env_kwargs, **kwargs)
    transform = make_transforms(transform_cfgs)
    if transform is None:
        return env
    from torchrl.envs import TransformedEnv

    return TransformedEnv(env, transform)


# The training env's keys that describe the cell and its sensors (not the training distribution: l_xy,
# l_psi, z_init and the curriculum are set by the test cases), so evaluation runs in the same cell.
CELL_ENV_KEYS = ("pixels", "image_size", "grasp_noise_mm", "grasp_noise_deg", "friction", "camera_tilt_deg",
                 "camera_distance_mm", "camera_fovy_deg", *UNCERTAINTY_FIELDS)


def cell_env_kwargs(env_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The `CELL_ENV_KEYS` of a training env's `make_env` kwargs, for the evaluation envs."""
    return {k: env_kwargs[k] for k in CELL_ENV_KEYS if k in env_kwargs}


def env_transform_cfgs(cfg: DictConfig) -> list[dict]:
    transforms = cfg.get("env_transforms")
    return [] if transforms is None else list(OmegaConf.to_container(transforms, resolve=True))


def make_env_factory(cfg: DictConfig, extra_transforms: Sequence[Mapping[str, Any]] = (), *,
                     seed: int | None = None, episode_log: Sequence[Mapping[str, Any]] | None = None):
    """(env factory, make_env kwargs) of the training env: `cfg.env` + `cfg.env_transforms` + extras.
    `episode_log` (a resumed run's finished episodes) starts the z_init curriculum where the run left it."""
    env_kwargs = OmegaConf.to_container(cfg.env, resolve=True)
    if episode_log and env_kwargs.get("curriculum"):
        env_kwargs["curriculum"] = resumed_curriculum(env_kwargs["curriculum"], episode_log,
                                                      num_actors=int((cfg.get("collector") or {}).get("num_actors", 1)))
    transforms = env_transform_cfgs(cfg) + [dict(t) for t in extra_transforms]
    factory = functools.partial(transformed_env, env_kwargs, transforms,
                                seed=int(cfg.seed if seed is None else seed), device="cpu")
    return factory, env_kwargs


def curriculum_settings(curriculum: bool | Mapping[str, Any]) -> dict[str, Any]:
    """`ZInitCurriculum` arguments of a `make_env(curriculum=...)` value (True: the defaults), without its state."""
    settings = {} if curriculum is True else dict(curriculum)
    settings.pop("z_init_mm", None)
    settings.pop("consecutive", None)
    return settings


def episode_z_init(curriculum: bool | Mapping[str, Any] | None, episode_log: Sequence[Mapping[str, Any]]) -> list:
    """The z_init (mm) each training episode started at under `curriculum` (None / False: no curriculum, an
    empty list); exact for one actor (see :func:`resumed_curriculum`)."""
    if not curriculum:
        return []
    return ZInitCurriculum(**curriculum_settings(curriculum)).trace(e["success"] for e in episode_log)


def resumed_curriculum(curriculum: bool | Mapping[str, Any], episode_log: Sequence[Mapping[str, Any]], *,
                       num_actors: int = 1) -> dict[str, Any]:
    """The `make_env(curriculum=...)` mapping that continues a curriculum after `episode_log`'s episodes.

    The curriculum lives in the actor's env, so a checkpoint cannot hold it; with one actor it is a function of
    the episodes' successes in order, replayed here. With several, the log does not say which actor ran which
    episode, so each actor's curriculum restarts (a warning says so)."""
    settings = curriculum_settings(curriculum)
    if num_actors != 1:
        log.warning(f"resuming with {num_actors} actors: the z_init curriculum restarts at its start, since the "
                    f"episode log does not record which actor's curriculum each episode advanced")
        return settings
    state = ZInitCurriculum(**settings).replay(e["success"] for e in episode_log).state_dict()
    log.info(f"z_init curriculum resumed at {state['z_init_mm']:g} mm ({state['consecutive']} consecutive "
             f"successes) from {len(episode_log)} training episodes")
    return {**settings, **state}


def eval_transform(cfg: DictConfig, extra: Sequence[nn.Module | None] = ()):
    """The training env's transforms as one module for raw env tensordicts (None when there are none)."""
    return make_transforms(env_transform_cfgs(cfg), extra)


class EvalPolicy(nn.Module):
    """Evaluation/deployment policy on *raw* env tensordicts: the training env's transforms, then
    `policy` under DETERMINISTIC interaction (the actor's mode; latent means for MVDeepMDP)."""

    def __init__(self, policy: nn.Module, transform: nn.Module | None = None,
                 interaction: InteractionType = InteractionType.DETERMINISTIC):
        super().__init__()
        self.policy = policy
        self.transform = transform
        self.interaction = interaction

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with set_interaction_type(self.interaction):
            if self.transform is not None:
                tensordict = self.transform(tensordict)
            return self.policy(tensordict)
