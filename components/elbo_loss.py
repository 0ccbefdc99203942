r"""MVDeepMDP ELBO (thesis eq. 4.12-4.15, 4.19, 4.20) as a TorchRL ``LossModule``, and the update loop.

Objective (maximised in the thesis, eq. 4.14): :math:`\mathcal J_M = \mathcal J_{REW} - \beta\,\mathcal J_{DYN}`.
This module returns the *minimisation* objective :math:`-\mathcal J_M` split into ``loss_*`` terms whose
sum is :math:`-\mathcal J_M` (TorchRL convention: a trainer sums every ``loss_*`` entry)::

    loss_reward_views   = 1/M sum_i E_b[ -log p(r_t | z_t^i, a_t) ],      z_t^i ~ q_i(.|x_t^i)      (4.13, views)
    loss_reward_joint   =       E_b[ -log p(r_t | z_t^joint, a_t) ],      z_t^joint ~ q(.|X_t)     (4.13, joint)
    loss_dynamics_views = beta * 1/M sum_i E_b[ KL(q_i(z_{t+1}^i | x_{t+1}^i) || p_i(z_{t+1}^i | z_t^i, a_t)) ]  (4.12)
    loss_dynamics_joint = beta * E_b[ KL(q(z_{t+1}^joint | X_{t+1}) || p(z_{t+1}^joint | Z_t, a_t)) ]          (4.12)

``-log p(r | .) = 0.5 ((r - f_r)/0.2)^2 + log 0.2 + 0.5 log 2 pi`` (Gaussian NLL, sigma 0.2, constants kept);
KLs are closed-form diagonal-Gaussian KLs summed over the 128 latent dims; ``E_b`` is the batch mean.

Conditioning. Eq. 4.12 prints the posterior as :math:`q(\mathbf z_{t+1}^i\mid\mathbf x_t^i)` (and
:math:`q(\mathbf z_{t+1}^{joint}\mid\mathbf X_t)`, again in 4.15, 4.19, 4.20). Read literally that is
not an encoder output (the encoders map :math:`\mathbf x_t \mapsto \mathbf z_t`); the only posterior of
:math:`\mathbf z_{t+1}` in the model is the encoder applied to the *next* observation, as in DeepMDP /
DBC, where the latent transition is fitted to the embedding of :math:`s_{t+1}`. We therefore use
:math:`q_i(\mathbf z_{t+1}^i\mid\mathbf x_{t+1}^i)` and :math:`q(\mathbf z_{t+1}^{joint}\mid\mathbf X_{t+1})`
(same encoders and encoder-side fusion, applied to ``("next", obs)``), and read the typeset ``x_t`` as a
typo for ``x_{t+1}``.

Gradients (default, as eq. 4.12-4.14 and Algorithm 7 write it): both arguments of every KL are
differentiated, the posterior of ``x_{t+1}`` as well as the prior from ``z_t``, so the representation's next
pass keeps its graph (SAC's target still reads it without gradient: SACLoss computes it under ``no_grad``).
``detach_next_posterior=True`` (``ablation=stop_gradient``) makes the posterior side a target, the DBC
convention (``diff = (mu_pred - next_h.detach()) / sigma_pred``, Zhang et al. 2021): gradients then reach
only the prior side. Without the KL's pull on the posterior, nothing keeps the encoder stds off their
floor, and with equal stds across modalities a PoE is the mean of the means (the naive fusion).
``kl_balance=alpha`` (not in the thesis; DreamerV2's KL balancing, Hafner et al. 2021, eq. 2) keeps the value
of every KL and splits its gradient: ``alpha KL(sg(q) || p) + (1 - alpha) KL(q || sg(p))``, so both arguments
are trained but the posterior is pulled towards the prior ``(1-alpha)/alpha`` times as hard as the prior
towards the posterior. ``alpha = 0.5`` is half the as-written gradient; ``alpha = 1`` is the stop-gradient.
``detach_next_fusion_weights=True`` (not in the thesis; gPoE only) keeps every gradient but one: the joint KL
does not train the gPoE weights of the next-step posterior. The KL can shrink by down-weighting the sharpest
expert (a broader fused posterior sits closer to the prior); this switch tests whether that route is what
drives the pose's weight to ~0 under KL balancing (results/mvdeepmdp_gpoe_klbalance_thesis_unevaluated).

Variants:

* PoE, NaiveMean: Gaussian, same terms as gPoE.
* MoE (eq. 4.15): ``J_MoE = 1/M sum_i ( E_{z_t^i~q_i}[log p(r|z_t^i,a)] - KL(q_i(z_{t+1}|x_{t+1}^i) || p_i(z_{t+1}|z_t^i,a)) )``.
  With uniform mixture weights and the stratified estimator (``UniformMixture.stratified_rsample``: one
  reparameterised sample per expert), the reward expectation under the mixture equals the mean over
  experts, and the KL of two mixtures (no closed form) is replaced, as in eq. 4.15, by the per-expert
  KLs between the i-th posterior component and the i-th component of the joint-transition mixture. So
  eq. 4.15 *is* the joint objective and there are no separate view terms: the output has
  ``loss_reward_joint`` and ``loss_dynamics_joint`` only (``no_views`` changes nothing for MoE).
  With the feed-forward joint transition (MoE + eq. 4.20) the KL from the mixture to the Gaussian prior is
  the stratified Monte-Carlo estimate ``1/M sum_i [log q_MoE(z^i) - log p(z^i)]``, ``z^i ~ q_i(.|x_{t+1}^i)``.
* ``no_reward`` (§4.5.1): only eq. 4.12, no ``loss_reward_*`` entries.
* ``no_views`` (eq. 4.19): only the joint terms, no ``*_views`` entries. With the gPoE joint transition
  the unimodal transition models still receive gradient (the joint prior is built from them).
* ``no_joint_gpoe`` (eq. 4.20): the joint prior is the model's feed-forward ``joint_transition``
  ``p(z_{t+1}^joint | z_t^joint, a_t)``; needs a model built with ``joint_transition="feedforward"``.

Diagnostics (detached, not ``loss_*``): ``elbo`` (= J_M estimate = -sum of the loss terms), ``kl_views``,
``kl_joint`` (unweighted), ``kl_<modality>``, ``std_<modality>`` (mean encoder std at ``t``),
``std_joint``, ``prior_std_joint``, and for GPoE ``weight_<modality>`` (mean encoder gPoE weight over
batch and latent dims, sums to 1 over modalities) and ``transition_weight_<modality>`` (joint-transition
gPoE).

Update (Algorithm 7): :func:`make_mvdeepmdp_updater` plugs this loss into the off-policy core
(:mod:`peginsert.components.offpolicy_update`) as one representation objective stepped by AdamW(3e-4,
wd 0.01) over Phi, after the critic's step and before the actor's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.objectives import LossModule, SoftUpdate

from .fusion import GPoE
from .mvdeepmdp import MVDeepMDP, MVDeepMDPRepresentation, diag_gaussian_kl, read_latent_state
from .offpolicy_update import OffPolicyUpdater, RepresentationObjective, TransitionRepresentation, reward_of

__all__ = [
    "MVDeepMDPLoss",
    "make_mvdeepmdp_updater",
    "make_representation_optimizer",
]

class MVDeepMDPLoss(LossModule):
    """Negative MVDeepMDP ELBO (eq. 4.12-4.14; MoE eq. 4.15; ablations eq. 4.19/4.20).

    Input: a transition batch ``[B]`` with ``action``, ``("next", "reward")`` and the latent keys of obs and
    next obs that the representation pass (:class:`~peginsert.components.mvdeepmdp.MVDeepMDPRepresentation`)
    writes; the loss only reads them (a missing key is a KeyError naming it).

    Args:
        model: the :class:`~peginsert.components.mvdeepmdp.MVDeepMDP`.
        beta: KL weight (1.0).
        no_reward: drop eq. 4.13 (ablation 1 of §4.5).
        no_views: drop the unimodal terms (eq. 4.19).
        no_joint_gpoe: feed-forward joint transition (eq. 4.20). None = infer from the model
            (``model.joint_transition_type == "feedforward"``); an explicit value must agree with it.
        detach_next_posterior: stop-gradient on the posterior (next-observation) side of every KL, an
            ablation (see the module docstring); the updater then runs the next pass without graph.
        kl_balance: None (the KL as written: one gradient through both arguments) or ``alpha`` in [0, 1]:
            DreamerV2 KL balancing (module docstring). Closed-form KLs only, so not with the MoE
            feed-forward joint transition, whose KL is a Monte-Carlo estimate.
        detach_next_fusion_weights: hold the next-step posterior's gPoE weights constant in the joint KL
            (module docstring); no effect with fusions without learned weights (PoE, MoE, naive).
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``loss.set_keys(z_joint="embedding")``).

        Attributes:
            action: action ``[B, A]``. Defaults to ``"action"``.
            reward: reward, read at ``("next", reward)``, ``[B, 1]`` or ``[B]``. Defaults to ``"reward"``.
            z_joint: joint latent sample read by SAC, written at the root and under ``"next"``.
                Defaults to ``"z_joint"``.
            z_views, view_loc, view_scale, view_embedding: per-modality samples / posterior
                params / embeddings, ``[B, M, D]`` / ``[B, M, E]``.
            joint_loc, joint_scale: fused posterior params ``[B, D]``.
        """

        action: NestedKey = "action"
        reward: NestedKey = "reward"
        z_joint: NestedKey = "z_joint"
        z_views: NestedKey = "z_views"
        view_loc: NestedKey = "view_loc"
        view_scale: NestedKey = "view_scale"
        view_embedding: NestedKey = "view_embedding"
        joint_loc: NestedKey = "joint_loc"
        joint_scale: NestedKey = "joint_scale"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def __init__(
        self,
        model: MVDeepMDP,
        *,
        beta: float = 1.0,
        no_reward: bool = False,
        no_views: bool = False,
        no_joint_gpoe: bool | None = None,
        detach_next_posterior: bool = False,
        kl_balance: float | None = None,
        detach_next_fusion_weights: bool = False,
    ) -> None:
        super().__init__()
        feedforward = model.joint_transition_type == "feedforward"
        if no_joint_gpoe is None:
            no_joint_gpoe = feedforward
        if bool(no_joint_gpoe) != feedforward:
            raise ValueError(
                f"no_joint_gpoe={no_joint_gpoe} but the model's joint transition is "
                f"{model.joint_transition_type!r}; build the model with "
                f"joint_transition={'feedforward' if no_joint_gpoe else 'fusion'!r}"
            )
        if not beta >= 0:
            raise ValueError(f"beta must be >= 0, got {beta}")
        if kl_balance is not None:
            if not 0.0 <= kl_balance <= 1.0:
                raise ValueError(f"kl_balance must be None or in [0, 1], got {kl_balance}")
            if detach_next_posterior:
                raise ValueError("kl_balance and detach_next_posterior=True both set the KL's gradient; choose one "
                                 "(detach_next_posterior is kl_balance=1 without the next pass's graph)")
            if model.is_mixture and feedforward:
                raise ValueError("kl_balance needs closed-form KLs; the MoE feed-forward joint transition "
                                 "(no_joint_gpoe with fusion=moe) uses a Monte-Carlo KL estimate")
        if detach_next_fusion_weights and detach_next_posterior:
            raise ValueError("detach_next_fusion_weights and detach_next_posterior=True: the stop-gradient "
                             "already holds the whole next-step posterior constant; choose one")
        # only gPoE has learned fusion weights; for PoE, MoE and the naive mean there is nothing to hold, so one
        # loss config serves a sweep over fusions
        self.detach_next_fusion_weights = bool(detach_next_fusion_weights) and isinstance(model.fusion, GPoE)
        self.kl_balance = None if kl_balance is None else float(kl_balance)
        self.model = model
        self.beta = float(beta)
        self.no_reward = bool(no_reward)
        self.no_views = bool(no_views)
        self.no_joint_gpoe = bool(no_joint_gpoe)
        self.detach_next_posterior = bool(detach_next_posterior)
        self._in_keys = None
        self._out_keys = None

    # ------------------------------------------------------------------ keys
    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._in_keys = None
        self._out_keys = None

    @property
    def _state_keys(self) -> dict[str, NestedKey]:
        k = self.tensor_keys
        return {
            "view_loc": k.view_loc,
            "view_scale": k.view_scale,
            "view_embedding": k.view_embedding,
            "z_views": k.z_views,
            "joint_loc": k.joint_loc,
            "joint_scale": k.joint_scale,
            "z_joint": k.z_joint,
        }

    @property
    def in_keys(self) -> list[NestedKey]:
        if self._in_keys is None:
            obs = self.model.in_keys
            self._in_keys = [
                *obs,
                *[("next", k) for k in obs],
                self.tensor_keys.action,
                ("next", self.tensor_keys.reward),
            ]
        return self._in_keys

    @property
    def _views_in_objective(self) -> bool:
        return not (self.no_views or self.model.is_mixture)

    @property
    def loss_keys(self) -> list[str]:
        """The ``loss_*`` entries this configuration produces (their sum is -J_M)."""
        keys = []
        if not self.no_reward:
            keys += (["loss_reward_views"] if self._views_in_objective else []) + ["loss_reward_joint"]
        keys += (["loss_dynamics_views"] if self._views_in_objective else []) + ["loss_dynamics_joint"]
        return keys

    @property
    def out_keys(self) -> list[str]:
        if self._out_keys is None:
            mods = self.model.in_keys
            keys = [*self.loss_keys, "elbo", "kl_joint", "std_joint", "prior_std_joint"]
            if self._views_in_objective or self.model.is_mixture:
                keys.append("kl_views")
            if self._views_in_objective or self.model.is_mixture or not self.no_joint_gpoe:
                keys += [f"kl_{m}" for m in mods]
            keys += [f"std_{m}" for m in mods]
            if isinstance(self.model.fusion, GPoE):
                keys += [f"weight_{m}" for m in mods]
            if isinstance(self.model.transition_fusion, GPoE):
                keys += [f"transition_weight_{m}" for m in mods]
            self._out_keys = keys
        return self._out_keys

    # ------------------------------------------------------------------ loss
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self._state_keys
        missing = [k for k in (keys["z_joint"], ("next", keys["joint_loc"])) if k not in tensordict.keys(True)]
        if missing:
            raise KeyError(f"the ELBO reads the representation's keys; {missing} are missing: run the model's "
                           "representation pass first (MVDeepMDP.representation(), see make_mvdeepmdp_updater)")
        s_t = read_latent_state(tensordict, keys)
        s_n = read_latent_state(tensordict.get("next"), keys)
        if self.detach_next_posterior:
            s_n = s_n.detach()
        action = tensordict.get(self.tensor_keys.action).to(s_t.z_joint.dtype)
        reward = reward_of(tensordict, self.tensor_keys.reward, s_t.z_joint)
        model = self.model
        mods = model.in_keys
        out: dict[str, torch.Tensor] = {}
        diag: dict[str, torch.Tensor] = {}

        need_views_prior = self._views_in_objective or model.is_mixture or not self.no_joint_gpoe
        views = model.predict_views(s_t.z_views, action) if need_views_prior else None

        # ---------------- dynamics
        if model.is_mixture:
            kl_experts = self._mixture_kl(s_t, s_n, action, views)  # [M, B] or None (ff)
            if kl_experts is not None:
                kl_joint = kl_experts.mean(0)
                diag["kl_views"] = kl_experts.mean()
                diag.update({f"kl_{m}": kl_experts[i].mean() for i, m in enumerate(mods)})
            else:
                kl_joint = self._mixture_ff_kl(s_t, s_n, action)
                kl_v = self._kl(s_n.view_loc, s_n.view_scale, views[0], views[1])
                diag["kl_views"] = kl_v.mean()
                diag.update({f"kl_{m}": kl_v[i].mean() for i, m in enumerate(mods)})
            prior_scale = None
        else:
            if views is not None:
                kl_v = self._kl(s_n.view_loc, s_n.view_scale, views[0], views[1])  # [M, B]
                diag.update({f"kl_{m}": kl_v[i].mean() for i, m in enumerate(mods)})
                if self._views_in_objective:
                    out["loss_dynamics_views"] = self.beta * kl_v.mean()
                    diag["kl_views"] = kl_v.mean()
            prior = model.joint_prior(s_t, action, views)
            base = prior.base_dist
            prior_scale = base.scale
            next_loc, next_scale = s_n.joint_loc, s_n.joint_scale
            if self.detach_next_fusion_weights:
                next_loc, next_scale = model.fusion.loc_scale_fixed_weights(s_n.view_loc, s_n.view_scale,
                                                                            s_n.view_embedding)
            kl_joint = self._kl(next_loc, next_scale, base.loc, base.scale)  # [B]
        out["loss_dynamics_joint"] = self.beta * kl_joint.mean()
        diag["kl_joint"] = kl_joint.mean()

        # ---------------- reward
        if not self.no_reward:
            dec = model.reward_decoder
            if model.is_mixture:
                # stratified estimator of E_{z ~ q_MoE}[.]: the per-expert samples z_t^i (eq. 4.15)
                nll = dec.nll(dec(s_t.z_views, action), reward)  # [M, B]
                out["loss_reward_joint"] = nll.mean()
            elif self._views_in_objective:
                z = torch.cat([s_t.z_views, s_t.z_joint.unsqueeze(0)], 0)  # one decoder call, [M+1, B, D]
                nll = dec.nll(dec(z, action), reward)  # [M+1, B]
                out["loss_reward_views"] = nll[:-1].mean()
                out["loss_reward_joint"] = nll[-1].mean()
            else:
                out["loss_reward_joint"] = dec.nll(dec(s_t.z_joint, action), reward).mean()

        # ---------------- diagnostics
        with torch.no_grad():
            diag["elbo"] = -sum(v.detach() for v in out.values())
            diag["std_joint"] = s_t.joint_scale.detach().mean()
            if prior_scale is None:  # mixture: mean std of the joint-transition components
                prior_scale = views[1] if views is not None else s_t.joint_scale
            diag["prior_std_joint"] = prior_scale.detach().mean()
            for i, m in enumerate(mods):
                diag[f"std_{m}"] = s_t.view_scale[i].detach().mean()
            if isinstance(model.fusion, GPoE):
                w = model.fusion.weights(s_t.view_embedding.detach())
                for i, m in enumerate(mods):
                    diag[f"weight_{m}"] = w[i].mean()
            if isinstance(model.transition_fusion, GPoE) and views is not None:
                w = model.transition_fusion.weights(views[2].detach())
                for i, m in enumerate(mods):
                    diag[f"transition_weight_{m}"] = w[i].mean()
        diag = {k: v.detach() for k, v in diag.items()}
        return TensorDict({**out, **diag}, batch_size=[])

    def _kl(self, loc_q, scale_q, loc_p, scale_p) -> torch.Tensor:
        """``KL(q || p)`` (diagonal Gaussians, summed over the last dim), gradient split by ``kl_balance``."""
        if self.kl_balance is None:
            return diag_gaussian_kl(loc_q, scale_q, loc_p, scale_p)
        a = self.kl_balance
        train_prior = diag_gaussian_kl(loc_q.detach(), scale_q.detach(), loc_p, scale_p)
        train_posterior = diag_gaussian_kl(loc_q, scale_q, loc_p.detach(), scale_p.detach())
        return a * train_prior + (1.0 - a) * train_posterior

    def _mixture_kl(self, s_t, s_n, action, views) -> torch.Tensor | None:
        """Per-expert KLs ``[M, B]`` of eq. 4.15, or None for the feed-forward joint transition."""
        if self.no_joint_gpoe:
            return None
        q = self.model.fuse(s_n.view_loc, s_n.view_scale, s_n.view_embedding).experts.base_dist
        p = self.model.transition_fusion(*views).experts.base_dist
        return self._kl(q.loc, q.scale, p.loc, p.scale)

    def _mixture_ff_kl(self, s_t, s_n, action) -> torch.Tensor:
        """Stratified MC estimate of ``KL(q_MoE(z_{t+1}|X_{t+1}) || p_ff(z_{t+1}|z_t^joint, a))``, ``[B]``."""
        q = self.model.fuse(s_n.view_loc, s_n.view_scale, s_n.view_embedding)
        z = q.stratified_rsample()  # [M, B, D]
        p = self.model.joint_prior(s_t, action)
        return (q.log_prob(z) - p.log_prob(z)).mean(0)

    @staticmethod
    def total(losses: TensorDictBase | Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Sum of the ``loss_*`` entries (= -J_M)."""
        return sum(v for k, v in losses.items() if str(k).startswith("loss_"))


# --------------------------------------------------------------------------------------------------
# MVDeepMDP as a plug-in of the off-policy core (Algorithm 7)
# --------------------------------------------------------------------------------------------------


def make_representation_optimizer(
    model: nn.Module, *, lr: float = 3e-4, betas: Sequence[float] = (0.9, 0.999), weight_decay: float = 0.01
) -> torch.optim.AdamW:
    """AdamW over Phi (Table A.2: lr 3e-4, betas (0.9, 0.999), weight_decay 0.01); fused as SAC's Adam
    (:func:`peginsert.components.sac.make_sac_optimizers`)."""
    return torch.optim.AdamW(
        [p for p in model.parameters() if p.requires_grad],
        lr=lr,
        betas=tuple(betas),
        weight_decay=weight_decay,
        fused=True,
    )


def make_mvdeepmdp_updater(
    model: MVDeepMDP,
    action_spec,
    *,
    z_key: str = "z_joint",
    sample_latent: bool = True,
    beta: float = 1.0,
    no_reward: bool = False,
    no_views: bool = False,
    no_joint_gpoe: bool | None = None,
    detach_next_posterior: bool = False,
    kl_balance: float | None = None,
    detach_next_fusion_weights: bool = False,
    lr: float = 3e-4,
    weight_decay: float = 0.01,
    sac_lr: float = 3e-4,
    alpha_lr: float = 3e-4,
    alpha_betas: Sequence[float] = (0.5, 0.999),
    gamma: float = 0.95,
    tau: float = 0.01,
    alpha_init: float = 0.01,
    target_entropy: float | None = None,
    hidden: Sequence[int] = (512, 512),
    log_std_mapping: str = "softclamp",
    actor_update_every: int = 2,
    critic_trains_representation: bool = True,
    max_grad_norm: float | None = None,
    device: torch.device | str | None = None,
) -> OffPolicyUpdater:
    """The off-policy core with the ELBO plugged in: SAC on ``z_key``, AdamW on Phi.

    * representation: :class:`~peginsert.components.mvdeepmdp.MVDeepMDPRepresentation` on obs (graph) and next
      obs (graph too unless ``detach_next_posterior``: the ELBO differentiates both arguments of its KLs).
    * objective ``"representation"``: :class:`MVDeepMDPLoss`, stepped by AdamW over every model parameter,
      after the critic (Alg. 7 line 13); the critic's gradient reaches Phi when ``critic_trains_representation``.
    * SAC: actor/critics (2x512 ReLU, Table A.2) from ``make_sac_modules`` as a "state-only" SAC whose single
      feature key is ``z_key`` (``dim = model.latent_dim``): a reparameterised sample of ``q(z^joint | X)``
      (Algorithm 7 line 4). With ``sample_latent=False`` SAC (critic, actor and the collection policy) reads
      the fused posterior's mean instead (key ``joint_loc``) while the ELBO still samples: not in the thesis, a
      probe of whether the sampling noise of ``z^joint`` hides what a modality's mean adds.

    The returned updater also carries ``policy`` = ``TensorDictSequential(model.policy_module(<SAC key>), actor)``
    (raw observations in, ``action`` out; the collection and evaluation policy) and ``sac_modules``.
    """
    from .sac import make_sac_loss, make_sac_modules, make_sac_optimizers

    loss = MVDeepMDPLoss(
        model,
        beta=beta,
        no_reward=no_reward,
        no_views=no_views,
        no_joint_gpoe=no_joint_gpoe,
        detach_next_posterior=detach_next_posterior,
        kl_balance=kl_balance,
        detach_next_fusion_weights=detach_next_fusion_weights,
    )
    loss.set_keys(z_joint=z_key)
    sac_key = z_key if sample_latent else loss.tensor_keys.joint_loc
    z_spec = Composite({sac_key: Unbounded(shape=(model.latent_dim,))})
    modules = make_sac_modules(
        z_spec,
        action_spec,
        image_keys=(),
        state_keys=(sac_key,),
        use_encoder=False,
        hidden=hidden,
        log_std_mapping=log_std_mapping,  # softclamp: sigma starts near 1 (tanh: 0.007, no exploration)
        device=device,
    )
    sac_loss = make_sac_loss(modules, alpha_init=alpha_init, target_entropy=target_entropy, gamma=gamma)
    if device is not None:
        sac_loss.to(device)
    opts = make_sac_optimizers(sac_loss, lr=sac_lr, alpha_lr=alpha_lr, alpha_betas=alpha_betas)
    objective = RepresentationObjective(
        "representation", loss, make_representation_optimizer(model, lr=lr, weight_decay=weight_decay),
        needs_next_grad=not detach_next_posterior)
    updater = OffPolicyUpdater(
        sac_loss,
        critic_optimizer=opts.critic,
        actor_optimizer=opts.actor,
        alpha_optimizer=opts.alpha,
        target_updater=SoftUpdate(sac_loss, tau=float(tau)),
        representation=TransitionRepresentation(MVDeepMDPRepresentation(model, loss._state_keys)),
        objectives=[objective],
        actor_update_every=actor_update_every,
        critic_trains_representation=critic_trains_representation,
        max_grad_norm=max_grad_norm,
    )
    updater.policy = TensorDictSequential(
        model.policy_module(sac_key, sample=sample_latent),
        modules.actor,
        selected_out_keys=["loc", "scale", "action", *modules.actor.log_prob_keys],
    )
    updater.sac_modules = modules
    return updater
