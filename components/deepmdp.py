r"""DeepMDP (Gelada et al. 2019) as a representation objective of the off-policy core (thesis §4.3).

Representation (thesis §4.3: "the encoders' embeddings are concatenated and fed into the projection layer";
:class:`~peginsert.components.encoders.ProjectedEncoder`, ``make_sac_modules(latent_dim=...)``)::

    z = phi(s) = tanh(LayerNorm(W [e_camera_0 | e_camera_1 | e_pose | e_twist | e_wrench] + b))   deterministic

Latent models, both ``num_layers x (Linear -> LayerNorm -> SiLU)`` + Linear (the MVDeepMDP head design):
``Pbar(z, a)`` (latent transition, a point in latent space) and ``Rbar(z, a)`` (reward). The DeepMDP losses
(Gelada et al. 2019, Definition 2 / eq. 3-4, with the Wasserstein-1 distance between the pushforward
``phi P(.|s, a)`` and the deterministic prediction, which for a Dirac is an expectation of the distance)::

    L_Rbar = E_{s,a,r}[ | r - Rbar(phi(s), a) | ]
    L_Pbar = E_{s,a,s'}[ || phi(s') - Pbar(phi(s), a) ||_2 ]          (Euclidean norm over the latent dims)

``loss_reward = reward_coef * L_Rbar``, ``loss_transition = transition_coef * L_Pbar``; the gradient reaches
``phi`` through both ``phi(s)`` and ``phi(s')`` (the objective declares ``needs_next_grad``), as in the
paper, where ``phi`` is learned by both losses. ``detach_next_latent=True`` makes ``phi(s')`` a fixed target,
``|| sg(phi(s')) - Pbar(phi(s), a) ||``, as the DeepMDP baseline of DBC's code does (``next_h.detach()``,
facebookresearch/deep_bisim4control ``agent/deepmdp_agent.py``): the transition term can then no longer
shrink the target it is measured against. SAC (critic gradient into ``phi``, SAC-AE actor on a detached
``z``) is the core's; the objective's optimizer (AdamW 3e-4, wd 0.01: the representation optimizer of Table
A.2, as MVDeepMDP's) owns ``phi`` and the two models.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from .elbo_loss import make_representation_optimizer
from .encoders import ProjectedEncoder
from .fusion import ln_silu_mlp
from .offpolicy_update import OffPolicyUpdater, RepresentationObjective, reward_of
from .sac import SACModules, make_sac_updater

__all__ = ["DeepMDPLoss", "LatentMLP", "LatentTransitionLoss", "latent_size", "make_deepmdp_updater"]


class LatentMLP(nn.Module):
    """``Linear(MLP_{LN+SiLU}([*inputs]))``: a deterministic head on concatenated inputs."""

    def __init__(self, in_features: int, out_features: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.mlp = ln_silu_mlp(int(in_features), list(hidden))
        self.out = nn.Linear(self.mlp.out_features, int(out_features))

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.out(self.mlp(torch.cat(inputs, dim=-1)))


def latent_size(modules: SACModules) -> int:
    """The deterministic latent's size, or a ValueError when the encoder has no projection layer."""
    net = None if modules.encoder is None else modules.encoder.module
    if not isinstance(net, ProjectedEncoder):
        raise ValueError("DeepMDP and DBC read the projection layer's latent: build the modules with "
                         "make_sac_modules(latent_dim=...) (model/sac*_latent presets)")
    return int(net.out_features)


class LatentTransitionLoss(LossModule):
    """Base of the latent-model objectives (DeepMDP, DBC): they read the same transition keys."""

    @dataclass
    class _AcceptedKeys:
        """Keys (``loss.set_keys(latent=...)``): ``latent`` the representation's output (default
        ``"embedding"``, what SAC's heads read), ``action``, ``reward`` (read under ``"next"``)."""

        latent: NestedKey = "embedding"
        action: NestedKey = "action"
        reward: NestedKey = "reward"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        return [k.latent, ("next", k.latent), k.action, ("next", k.reward)]


class DeepMDPLoss(LatentTransitionLoss):
    """DeepMDP's reward and transition losses (module docstring) on the representation's latent.

    Reads ``latent`` and ``("next", latent)`` (written by the core's representation pass), ``action`` and
    ``("next", reward)``; returns ``loss_reward``, ``loss_transition`` and the detached diagnostic
    ``transition_error`` (= ``L_Pbar``)."""

    def __init__(self, *, latent_dim: int, action_dim: int, hidden: Sequence[int] = (512, 512),
                 reward_coef: float = 1.0, transition_coef: float = 1.0) -> None:
        super().__init__()
        if not reward_coef >= 0 or not transition_coef >= 0:
            raise ValueError(f"coefficients must be >= 0, got reward_coef={reward_coef}, "
                             f"transition_coef={transition_coef}")
        self.transition = LatentMLP(latent_dim + action_dim, latent_dim, hidden)
        self.reward = LatentMLP(latent_dim + action_dim, 1, hidden)
        self.reward_coef, self.transition_coef = float(reward_coef), float(transition_coef)

    @property
    def out_keys(self) -> list[str]:
        return ["loss_reward", "loss_transition", "transition_error"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        z, z_next = tensordict.get(k.latent), tensordict.get(("next", k.latent))
        action = tensordict.get(k.action).to(z.dtype)
        reward = reward_of(tensordict, k.reward, z)
        l_reward = (reward - self.reward(z, action)).abs().mean()
        l_transition = torch.linalg.vector_norm(z_next - self.transition(z, action), dim=-1).mean()
        return TensorDict({"loss_reward": self.reward_coef * l_reward,
                           "loss_transition": self.transition_coef * l_transition,
                           "transition_error": l_transition.detach()}, batch_size=[])


def make_deepmdp_updater(
    modules: SACModules,
    *,
    hidden: Sequence[int] = (512, 512),
    reward_coef: float = 1.0,
    transition_coef: float = 1.0,
    detach_next_latent: bool = False,
    representation_lr: float = 3e-4,
    weight_decay: float = 0.01,
    **sac_kwargs,
) -> OffPolicyUpdater:
    """The core with :class:`DeepMDPLoss` as objective ``"deepmdp"``: AdamW(``representation_lr``,
    ``weight_decay``) over the encoder (projection included) and both models, stepped after the critic with the
    critic's gradient on the encoder. ``hidden``: the models' LN+SiLU layers (2 x 512, as MVDeepMDP's).
    ``detach_next_latent``: ``phi(s')`` enters the transition term as a constant (module docstring); the core
    then encodes the next observation without a graph.
    ``**sac_kwargs``: forwarded to :func:`~peginsert.components.sac.make_sac_updater`."""
    loss = DeepMDPLoss(latent_dim=latent_size(modules), action_dim=int(modules.action_spec.shape[-1]), hidden=hidden,
                       reward_coef=reward_coef, transition_coef=transition_coef)
    loss.set_keys(latent=modules.embedding_key)
    device = next(modules.encoder.parameters()).device
    loss.to(device)
    optimizer = make_representation_optimizer(nn.ModuleList([modules.encoder, loss]), lr=representation_lr,
                                              weight_decay=weight_decay)
    objective = RepresentationObjective("deepmdp", loss, optimizer, needs_next_grad=not detach_next_latent)
    return make_sac_updater(modules, objectives=[objective], **sac_kwargs)
