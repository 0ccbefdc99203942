r"""PAD, Policy Adaptation during Deployment (Hansen et al. 2021), with inverse dynamics as its self-supervised
task (thesis §4.3), as a representation objective of the off-policy core plus its test-time adaptation.

Training (jointly with SAC, PAD eq. 3-4): an inverse-dynamics head ``g`` on the *shared* encoder ``phi``
predicts the action between two consecutive observations; its loss trains ``phi`` and ``g`` together with the
critic's gradient on ``phi``::

    ahat_t = g(phi_c(s_t), phi_c(s_{t+1}))                   phi_c: the camera modalities' embeddings
    L_ID   = E_t[ ||ahat_t - a_t||_2^2 ]                     (loss_inverse_dynamics = coef * L_ID)

``g`` = MLP 2 x 512 ReLU -> tanh, scaled to the action spec's bounds. It reads the camera embeddings only
(``id_keys``, default every camera): with the pose in its input the action is nearly ``pose_{t+1} - pose_t``
and the task would not shape the visual features, which are what a new scene changes. Both ``phi(s_t)`` and
``phi(s_{t+1})`` carry the gradient (the objective declares ``needs_next_grad``). As in PAD's training code,
the sampled batch is randomly shifted (DrQ's shift, PAD's crops at our resolutions).

Test time (:func:`adapt_encoder`, PAD Alg. 1): the policy acts in the test env; after every env step the
transition ``(s_t, a_t, s_{t+1})`` it just saw gives one gradient step of ``L_ID`` on ``phi`` alone (head,
actor and critics frozen), on ``batch_size`` random shifts of that one transition (PAD: 32 crops). No reward
is read: the transition is built from the observation keys and the action only. ``steps`` is the number of
env steps, and so of gradient steps; PAD adapts for as long as it is deployed (its episodes: 500 steps), so
``steps`` is the deployment length of the scenario that calls it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP
from torchrl.objectives import LossModule

from .augmentations import RandomShift
from .augmented_sac import camera_keys, make_shift
from .elbo_loss import make_representation_optimizer
from .offpolicy_update import OffPolicyUpdater, RepresentationObjective
from .sac import SACModules, make_sac_updater

__all__ = ["InverseDynamicsLoss", "adapt_encoder", "embedding_slices", "make_pad_updater"]


def embedding_slices(modules: SACModules, keys: Sequence[str]) -> list[int]:
    """Indices of the modalities ``keys`` in the encoder's concatenated embedding ``[e_1 | ... | e_M]``."""
    net = modules.encoder.module
    if not hasattr(net, "encoders"):
        raise ValueError(f"PAD reads per-modality embeddings of a MultimodalEncoder, got {type(net).__name__}")
    index, start = [], 0
    unknown = [k for k in keys if k not in net.encoders]
    if unknown or not keys:
        raise ValueError(f"id_keys {list(keys)} must name modalities of the encoder {list(net.encoders)}")
    for k, enc in net.encoders.items():
        if k in keys:
            index += range(start, start + enc.out_features)
        start += enc.out_features
    return index


class InverseDynamicsLoss(LossModule):
    """PAD's inverse-dynamics loss (module docstring) on the encoder's embedding at ``t`` and ``t + 1``.

    Args:
        feature_index: which entries of the embedding the head reads (:func:`embedding_slices`).
        action_spec: bounded action spec (the head's tanh is scaled to its low/high).
        hidden: the head's ReLU layers (PAD's head: an MLP; 2 x 512 as SAC's heads here).
        coef: weight of ``L_ID``.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys: ``embedding`` (the encoder's output, read at the root and under ``"next"``), ``action``."""

        embedding: NestedKey = "embedding"
        action: NestedKey = "action"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def __init__(self, *, feature_index: Sequence[int], action_spec, hidden: Sequence[int] = (512, 512),
                 coef: float = 1.0) -> None:
        super().__init__()
        if not coef > 0:
            raise ValueError(f"coef must be > 0, got {coef}")
        self.register_buffer("feature_index", torch.as_tensor(list(feature_index), dtype=torch.long))
        action_dim = int(action_spec.shape[-1])
        self.head = MLP(in_features=2 * len(feature_index), out_features=action_dim,
                        num_cells=[int(h) for h in hidden], activation_class=nn.ReLU)
        low, high = action_spec.space.low.float(), action_spec.space.high.float()
        self.register_buffer("action_mid", (high + low) / 2)
        self.register_buffer("action_half", (high - low) / 2)
        self.coef = float(coef)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        return [k.embedding, ("next", k.embedding), k.action]

    @property
    def out_keys(self) -> list[str]:
        return ["loss_inverse_dynamics", "inverse_dynamics_error"]

    def predict(self, embedding: torch.Tensor, next_embedding: torch.Tensor) -> torch.Tensor:
        """``ahat = mid + half * tanh(g([phi_c(s), phi_c(s')]))``."""
        x = torch.cat([embedding[..., self.feature_index], next_embedding[..., self.feature_index]], -1)
        return self.action_mid + self.action_half * torch.tanh(self.head(x))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        e, e_next = tensordict.get(k.embedding), tensordict.get(("next", k.embedding))
        action = tensordict.get(k.action).to(e.dtype)
        l_id = (self.predict(e, e_next) - action).pow(2).sum(-1).mean()
        return TensorDict({"loss_inverse_dynamics": self.coef * l_id, "inverse_dynamics_error": l_id.detach()},
                          batch_size=[])


def make_pad_updater(
    modules: SACModules,
    *,
    id_keys: Sequence[str] | None = None,
    hidden: Sequence[int] = (512, 512),
    coef: float = 1.0,
    representation_lr: float = 3e-4,
    weight_decay: float = 0.0,
    pad: int | None = None,
    pad_at_64: int = 4,
    **sac_kwargs,
) -> OffPolicyUpdater:
    """The core with :class:`InverseDynamicsLoss` as objective ``"pad"`` on randomly shifted batches:
    Adam(W)(``representation_lr``, ``weight_decay``; 0: plain Adam, the encoder's optimizer in SAC) over the
    encoder and the head. ``id_keys`` None: the camera modalities. ``**sac_kwargs``: forwarded to
    :func:`~peginsert.components.sac.make_sac_updater`."""
    keys = camera_keys(modules) if id_keys is None else list(id_keys)
    loss = InverseDynamicsLoss(feature_index=embedding_slices(modules, keys), action_spec=modules.action_spec,
                               hidden=hidden, coef=coef)
    loss.set_keys(embedding=modules.embedding_key)
    loss.to(next(modules.encoder.parameters()).device)
    optimizer = make_representation_optimizer(nn.ModuleList([modules.encoder, loss]), lr=representation_lr,
                                              weight_decay=weight_decay)
    objective = RepresentationObjective("pad", loss, optimizer, needs_next_grad=True)
    return make_sac_updater(modules, objectives=[objective], augmentation=make_shift(modules, pad=pad,
                                                                                     pad_at_64=pad_at_64), **sac_kwargs)


def adapt_encoder(
    env: EnvBase,
    policy: TensorDictModule,
    encoder: TensorDictModule,
    loss: InverseDynamicsLoss,
    *,
    steps: int,
    lr: float = 3e-4,
    batch_size: int = 32,
    augmentation: RandomShift | None = None,
    exploration: ExplorationType = ExplorationType.DETERMINISTIC,
) -> list[float]:
    """PAD's test-time adaptation (module docstring): ``steps`` env steps of ``policy`` in ``env`` (which must
    use ``encoder``), each followed by one Adam(``lr``) step of ``L_ID`` on ``encoder``'s parameters only, on
    ``batch_size`` copies of the latest transition through ``augmentation`` (None: no augmentation). Episodes
    are reset as they end. Returns ``L_ID`` before each step. Reads no reward, changes no head, actor or critic."""
    if int(steps) != steps or steps < 0 or int(batch_size) < 1:
        raise ValueError(f"steps must be an integer >= 0 and batch_size >= 1, got steps={steps}, "
                         f"batch_size={batch_size}")
    if tuple(env.batch_size) != ():
        raise ValueError(f"adapt_encoder steps one unbatched env (PAD adapts on its own stream), got batch_size "
                         f"{tuple(env.batch_size)}")
    optimizer = torch.optim.Adam([p for p in encoder.parameters() if p.requires_grad], lr=lr)
    frozen = [p for p in loss.parameters() if p.requires_grad]
    for p in frozen:
        p.requires_grad_(False)  # the head is fixed: its gradient is neither computed nor stepped
    try:
        return _adapt(env, policy, encoder, loss, optimizer, int(steps), int(batch_size), augmentation, exploration)
    finally:
        for p in frozen:
            p.requires_grad_(True)


def _adapt(env, policy, encoder, loss, optimizer, steps, batch_size, augmentation, exploration) -> list[float]:
    obs_keys = list(encoder.in_keys)
    action_key = loss.tensor_keys.action
    losses: list[float] = []
    td = env.reset()
    for _ in range(steps):
        with torch.no_grad(), set_exploration_type(exploration):
            td = policy(td)
        td, root = env.step_and_maybe_reset(td)
        # the self-supervised sample: observations and action only, never the reward
        nxt = td.get("next")
        transition = TensorDict({**{k: td.get(k) for k in obs_keys}, action_key: td.get(action_key),
                                 "next": TensorDict({k: nxt.get(k) for k in obs_keys}, [])}, [])
        batch = transition.expand(batch_size).clone()
        if augmentation is not None:
            batch = augmentation(batch)
        encoder(batch)
        encoder(batch.get("next"))
        l_id = loss(batch)["loss_inverse_dynamics"] / loss.coef
        optimizer.zero_grad(set_to_none=True)
        l_id.backward()
        optimizer.step()
        losses.append(float(l_id.detach()))
        td = root
    return losses
