r"""Deep Bisimulation for Control (Zhang et al. 2021) as a representation objective of the off-policy core.

Same latent as DeepMDP (thesis §4.3: "the latent representation of the DBC is obtained from the projection
layer"): ``z = phi(s)`` from :class:`~peginsert.components.encoders.ProjectedEncoder`. DBC's models:

* probabilistic transition ``P(z' | z, a) = N(mu(z, a), diag sigma(z, a)^2)``
  (:class:`~peginsert.components.mvdeepmdp.GaussianMLP`, softplus std + ``min_std``);
* reward ``Rhat(mu(z, a))``, on the predicted next latent mean as in DBC's code.

Losses on a batch ``i = 1..B`` paired with a random permutation ``j = perm(i)`` (DBC eq. 4; ``bar`` is
stop-gradient)::

    loss_bisimulation = c * E_i[ ( ||z_i - z_j||_1 - |r_i - r_j| - gamma W_2(P(.|zbar_i, a_i), P(.|zbar_j, a_j)) )^2 ]
        W_2(N(mu_i, s_i^2), N(mu_j, s_j^2)) = sqrt( ||mu_i - mu_j||_2^2 + ||s_i - s_j||_2^2 )   (diagonal Gaussians)
    loss_transition   = E_i[ mean_d ( 0.5 ((mu_d(z_i, a_i) - zbar'_{i,d}) / sigma_d)^2 + log sigma_d ) ]
    loss_reward       = E_i[ (Rhat(mu(z_i, a_i)) - r_i)^2 ]

``c = bisim_coef`` (DBC: 0.5), ``gamma`` SAC's discount. The next latent ``z'`` is detached (DBC:
``next_h.detach()``), so the representation's next pass runs without graph; ``z_i`` in the bisimulation
term carries the graph, the transition inside it does not.

``metric_form="paper"`` (default) takes the norms of eq. 4 (L1 over the latent, W_2 over the Gaussians): the
whole latent distance is matched to a reward-scale target. DBC's released code (``update_encoder``) matches
each latent dimension to it instead, with Huber distances (``smooth_l1``, beta 1)::

    metric_form="code":  E_{i,d}[ ( h(z_id - z_jd) - h(r_i - r_j) - gamma sqrt((mu_id - mu_jd)^2 + (s_id - s_jd)^2) )^2 ]
        h(x) = 0.5 x^2 if |x| < 1 else |x| - 0.5

which asks each of the D dimensions for the distance the paper's form asks of their sum.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn

from .deepmdp import LatentMLP, LatentTransitionLoss, latent_size
from .elbo_loss import make_representation_optimizer
from .mvdeepmdp import GaussianMLP
from .offpolicy_update import OffPolicyUpdater, RepresentationObjective, reward_of
from .sac import SACModules, make_sac_updater

__all__ = ["DBCLoss", "METRIC_FORMS", "bisimulation_loss", "bisimulation_loss_code_form", "bisimulation_terms",
           "make_dbc_updater"]


def bisimulation_terms(z: torch.Tensor, reward: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor,
                       perm: torch.Tensor, gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 4's two sides per pair ``j = perm[i]``: ``||z_i - z_j||_1`` and ``|r_i - r_j| + gamma W_2(i, j)``,
    each ``[B]``; ``mu``/``sigma`` of the transition from the detached latent, ``reward [B, 1]``."""
    z_dist = (z - z[perm]).abs().sum(-1)
    r_dist = (reward - reward[perm]).abs().sum(-1)
    w2 = ((mu - mu[perm]).pow(2).sum(-1) + (sigma - sigma[perm]).pow(2).sum(-1)).sqrt()
    return z_dist, r_dist + gamma * w2


def bisimulation_loss(z: torch.Tensor, reward: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor,
                      perm: torch.Tensor, gamma: float) -> torch.Tensor:
    """``E_i[(||z_i - z_j||_1 - |r_i - r_j| - gamma W_2(i, j))^2]`` (module docstring, :func:`bisimulation_terms`)."""
    z_dist, target = bisimulation_terms(z, reward, mu, sigma, perm, gamma)
    return (z_dist - target).pow(2).mean()


def bisimulation_loss_code_form(z: torch.Tensor, reward: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor,
                                perm: torch.Tensor, gamma: float) -> torch.Tensor:
    """DBC's code: the bisimulation residual per latent dimension with Huber distances (module docstring)."""
    z_dist = F.smooth_l1_loss(z, z[perm], reduction="none")
    r_dist = F.smooth_l1_loss(reward, reward[perm], reduction="none")
    w2 = ((mu - mu[perm]).pow(2) + (sigma - sigma[perm]).pow(2)).sqrt()
    return (z_dist - r_dist - gamma * w2).pow(2).mean()


#: DBCLoss(metric_form=...): eq. 4 as the paper writes it, or DBC's released code
METRIC_FORMS = ("paper", "code")


class DBCLoss(LatentTransitionLoss):
    """DBC's bisimulation, transition and reward losses (module docstring).

    Reads ``latent`` and ``("next", latent)``, ``action``, ``("next", reward)``; returns ``loss_bisimulation``,
    ``loss_transition``, ``loss_reward`` and the detached diagnostics ``latent_distance`` (mean
    ``||z_i - z_j||_1``) and ``bisimilarity`` (mean ``|r_i - r_j| + gamma W_2``), in the paper's norms whatever
    ``metric_form`` trains. The pairing draws a permutation from torch's global RNG."""

    def __init__(self, *, latent_dim: int, action_dim: int, hidden: Sequence[int] = (512, 512),
                 bisim_coef: float = 0.5, gamma: float = 0.95, min_std: float = 1e-4,
                 metric_form: str = "paper") -> None:
        super().__init__()
        if not bisim_coef >= 0:
            raise ValueError(f"bisim_coef must be >= 0, got {bisim_coef}")
        if not 0 <= gamma <= 1:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        if metric_form not in METRIC_FORMS:
            raise ValueError(f"metric_form must be one of {sorted(METRIC_FORMS)}, got {metric_form!r}")
        self.metric_form = metric_form
        self.transition = GaussianMLP(in_features=latent_dim + action_dim, latent_dim=latent_dim,
                                      hidden_sizes=hidden, min_std=min_std)
        self.reward = LatentMLP(latent_dim, 1, hidden)
        self.bisim_coef, self.gamma = float(bisim_coef), float(gamma)

    @property
    def out_keys(self) -> list[str]:
        return ["loss_bisimulation", "loss_transition", "loss_reward", "latent_distance", "bisimilarity"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        z = tensordict.get(k.latent)
        z_next = tensordict.get(("next", k.latent)).detach()
        action = tensordict.get(k.action).to(z.dtype)
        reward = reward_of(tensordict, k.reward, z)
        za = torch.cat([z, action], -1)
        mu, sigma, _ = self.transition(za)
        loss_transition = (0.5 * ((mu - z_next) / sigma).pow(2) + sigma.log()).mean()
        loss_reward = (self.reward(mu) - reward).pow(2).mean()
        mu_bar, sigma_bar = mu.detach(), sigma.detach()  # the transition from zbar: same values, no graph
        perm = torch.randperm(z.shape[0], device=z.device)
        z_dist, target = bisimulation_terms(z, reward, mu_bar, sigma_bar, perm, self.gamma)
        loss_bisim = ((z_dist - target).pow(2).mean() if self.metric_form == "paper"
                      else bisimulation_loss_code_form(z, reward, mu_bar, sigma_bar, perm, self.gamma))
        return TensorDict({"loss_bisimulation": self.bisim_coef * loss_bisim, "loss_transition": loss_transition,
                           "loss_reward": loss_reward, "latent_distance": z_dist.detach().mean(),
                           "bisimilarity": target.mean()}, batch_size=[])


def make_dbc_updater(
    modules: SACModules,
    *,
    hidden: Sequence[int] = (512, 512),
    bisim_coef: float = 0.5,
    min_std: float = 1e-4,
    representation_lr: float = 3e-4,
    weight_decay: float = 0.01,
    gamma: float = 0.95,
    metric_form: str = "paper",
    **sac_kwargs,
) -> OffPolicyUpdater:
    """The core with :class:`DBCLoss` as objective ``"dbc"``: AdamW(``representation_lr``, ``weight_decay``) over
    the encoder (projection included) and both models (DBC steps its encoder with the critic's and the
    bisimulation gradient). ``gamma`` is SAC's discount and the bisimulation metric's; ``min_std`` DBC's sigma
    floor (1e-4); ``metric_form`` the paper's eq. 4 or DBC's code (:data:`METRIC_FORMS`). ``**sac_kwargs``:
    forwarded to :func:`~peginsert.components.sac.make_sac_updater`."""
    loss = DBCLoss(latent_dim=latent_size(modules), action_dim=int(modules.action_spec.shape[-1]), hidden=hidden,
                   bisim_coef=bisim_coef, gamma=gamma, min_std=min_std, metric_form=metric_form)
    loss.set_keys(latent=modules.embedding_key)
    loss.to(next(modules.encoder.parameters()).device)
    optimizer = make_representation_optimizer(nn.ModuleList([modules.encoder, loss]), lr=representation_lr,
                                              weight_decay=weight_decay)
    objective = RepresentationObjective("dbc", loss, optimizer, needs_next_grad=False)
    return make_sac_updater(modules, objectives=[objective], gamma=gamma, **sac_kwargs)
