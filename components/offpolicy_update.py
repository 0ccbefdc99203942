r"""One off-policy update for every representation learner (thesis Algorithm 7).

SAC runs on the features a *representation* module writes; auxiliary representation objectives
(MVDeepMDP's ELBO, and the next methods' losses) plug in beside it, each with its own optimizer.
Per update ``n`` (counted from 1) on one sampled batch::

    0. augment      optional Transform on the sampled batch (DrQ / SVEA; stored frames untouched); with
                    ``critic_views`` (components/critic_views.py) the critic sees several augmented copies, target
                    averaged over the target views (DrQ K/M, SVEA alpha/beta); view 0 feeds steps 3-4
    1. represent    representation(td): features of obs (with graph) and of ("next", obs) (no graph, unless
                    an objective needs the next-step graph, e.g. the ELBO without stop-gradient)
    2. critic       Alg. 7 line 12: L_Q = SACLoss.qvalue_v2_loss; backward; clip; critic optimizer step
    3. model        line 13: per objective, L = sum of its loss_* terms on the same td; backward (the first
                    one's with L_Q's where they share no parameter: ``one_backward``); clip; its optimizer step
    4. actor, alpha lines 14-15, every `actor_update_every` updates: the representation is recomputed with
                    the updated parameters (no graph: SAC-AE, no actor gradient into the representation)
                    and SACLoss.actor_loss / alpha_loss run on it with the updated critic; one backward of
                    L_pi + L_alpha (disjoint parameters), then the actor step, then the temperature step
    5. targets      line 16: SoftUpdate (Polyak) of the target critics, every update

Who trains the representation. ``critic_trains_representation=True`` (default, SAC-AE / DBC style; §3.4
shares the encoder between critic and actor) lets the critic's gradient reach it. Its parameters belong to
exactly one optimizer: the critic's when no objective owns them (SAC, DrQ), otherwise the owning
objective's (MVDeepMDP: AdamW over Phi), which then steps the sum of the critic's and its own gradient
at line 13. When the critic's step has already moved representation parameters and an objective follows,
the representation is recomputed before that objective (its graph would be stale).

The updater alone owns the schedule, the priorities (``td_error`` written into the sampled batch for
``update_tensordict_priority``), gradient clipping, finiteness checks and ``state_dict``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import LossModule, SACLoss

from .critic_views import CriticView, check_views, multiview_qvalue_loss
from .sac_private import priority_weight, reduce_loss

__all__ = [
    "CriticView",
    "NonFiniteLossError",
    "OffPolicyUpdater",
    "RepresentationObjective",
    "TransitionRepresentation",
    "reward_of",
    "sac_alpha_loss",
]


class NonFiniteLossError(FloatingPointError):
    """A loss term or gradient norm is NaN/inf; names the term and the steps already applied."""


class TransitionRepresentation(TensorDictModuleBase):
    """Runs a per-observation module on a transition batch: on the root (with graph) and on ``"next"``
    (under ``no_grad`` unless ``next_grad``). In and out keys are the module's, at both levels."""

    def __init__(self, module: TensorDictModuleBase, *, next_grad: bool = False) -> None:
        super().__init__()
        self.module = module
        self.next_grad = bool(next_grad)
        self.in_keys = [*module.in_keys, *[("next", k) for k in module.in_keys]]
        self.out_keys = [*module.out_keys, *[("next", k) for k in module.out_keys]]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.module(tensordict)
        with torch.set_grad_enabled(torch.is_grad_enabled() and self.next_grad):
            self.module(tensordict.get("next"))
        return tensordict


@dataclass
class RepresentationObjective:
    """An auxiliary representation loss and the optimizer that steps it (Alg. 7 line 13).

    ``loss`` reads the representation's keys and returns ``loss_*`` terms (summed) plus detached
    diagnostics (logged). ``needs_next_grad``: the loss differentiates through the next-step
    representation (e.g. both arguments of the ELBO's KL)."""

    name: str
    loss: LossModule
    optimizer: torch.optim.Optimizer
    needs_next_grad: bool = False


def sac_alpha_loss(loss: SACLoss, log_prob: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
    """SACLoss' temperature loss reduced as ``SACLoss.forward`` does (priority weights included).

    TorchRL exposes ``alpha_loss`` unreduced; the reduction comes from :mod:`.sac_private` (the one wrapper
    of private TorchRL members). tests/test_offpolicy_update.py compares it with ``SACLoss.forward`` so that
    an upgrade that breaks it fails loudly."""
    return reduce_loss(loss, loss.alpha_loss(log_prob), tensordict, priority_weight(loss, tensordict))


def reward_of(td: TensorDictBase, key, like: torch.Tensor) -> torch.Tensor:
    """A transition batch's ``("next", key)`` reward as ``[B, 1]`` in the dtype of ``like`` (for the objectives)."""
    r = td.get(("next", key))
    return (r.unsqueeze(-1) if r.shape == td.batch_size else r).to(like.dtype)


def _params(optimizer: torch.optim.Optimizer | None) -> list[torch.Tensor]:
    return [] if optimizer is None else [p for g in optimizer.param_groups for p in g["params"]]


class OffPolicyUpdater:
    """SAC on a representation with pluggable objectives, one :meth:`update` per sampled batch.

    Args:
        sac_loss: TorchRL ``SACLoss`` whose actor and critics read the representation's features.
        critic_optimizer, actor_optimizer, alpha_optimizer: SAC's optimizers (alpha None when fixed).
        target_updater: ``SoftUpdate`` on ``sac_loss``.
        representation: TensorDict module writing the features from the observations of a transition
            batch (e.g. :class:`TransitionRepresentation`), or None when the heads read observations.
        objectives: auxiliary representation losses, stepped in order after the critic.
        augmentation: callable on the sampled batch (a TorchRL Transform), applied first; None: none.
        critic_views: None (one copy: ``SACLoss.qvalue_v2_loss``, the SAC / MVDeepMDP path) or
            :class:`~peginsert.components.critic_views.CriticView` s, each a further augmentation of the
            (augmented) batch with its weight in the critic loss and whether its next obs enters the averaged
            target; view 0 feeds the objectives and the actor.
        actor_update_every: actor/alpha period (thesis: 2).
        critic_trains_representation: let the critic's gradient reach the representation.
        max_grad_norm: clip each optimizer's gradient norm to this (None: no clipping).
        one_backward: where the critic's step moves no representation parameter and the first objective owns
            no critic parameter, one backward of ``L_Q + L_objective`` feeds both steps (same gradients, same
            order; the encoders' backward on the observation runs once). False: a backward per step (tested equal).
    """

    def __init__(
        self,
        sac_loss: SACLoss,
        *,
        critic_optimizer: torch.optim.Optimizer,
        actor_optimizer: torch.optim.Optimizer,
        alpha_optimizer: torch.optim.Optimizer | None,
        target_updater,
        representation: TensorDictModuleBase | None = None,
        objectives: Sequence[RepresentationObjective] = (),
        augmentation: Callable[[TensorDictBase], TensorDictBase] | None = None,
        critic_views: Sequence[CriticView] | None = None,
        actor_update_every: int = 2,
        critic_trains_representation: bool = True,
        max_grad_norm: float | None = None,
        one_backward: bool = True,
    ) -> None:
        if int(actor_update_every) < 1:
            raise ValueError(f"actor_update_every must be >= 1, got {actor_update_every}")
        if max_grad_norm is not None and not max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0 or None, got {max_grad_norm}")
        names = [o.name for o in objectives]
        reserved = {"critic", "actor", "alpha"}
        if len(set(names)) != len(names) or reserved & set(names):
            raise ValueError(f"objective names must be unique and not in {sorted(reserved)}, got {names}")
        if objectives and representation is None:
            raise ValueError("representation objectives need a representation module to train")
        self.loss = sac_loss
        self.critic_optimizer = critic_optimizer
        self.actor_optimizer = actor_optimizer
        self.alpha_optimizer = alpha_optimizer
        self.target_updater = target_updater
        self.representation = representation
        self.objectives = list(objectives)
        self.augmentation = augmentation
        self.critic_views = None if critic_views is None else check_views(critic_views)
        self.actor_update_every = int(actor_update_every)
        self.critic_trains_representation = bool(critic_trains_representation)
        self.max_grad_norm = max_grad_norm
        self.num_updates = 0
        rep_ids = {id(p) for p in representation.parameters()} if representation is not None else set()
        self._critic_moves_representation = any(id(p) in rep_ids for p in _params(critic_optimizer))
        if isinstance(representation, TransitionRepresentation):
            representation.next_grad = any(o.needs_next_grad for o in self.objectives)
        if self._critic_moves_representation and not self.critic_trains_representation:
            raise ValueError("critic_trains_representation=False, but the critic optimizer holds "
                             "representation parameters")
        first = self.objectives[0] if self.objectives else None  # its gradient must not reach the critic
        shares = first is not None and bool({id(p) for p in [*_params(first.optimizer), *first.loss.parameters()]}
                                            & {id(p) for p in _params(critic_optimizer)})
        self.one_backward = bool(one_backward) and not (first is None or self._critic_moves_representation or shares)

    # ---------------------------------------------------------------------------- optimizers
    @property
    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """Every optimizer by name (checkpoint layout: ``<name>_optimizer``)."""
        out = {"critic": self.critic_optimizer, "actor": self.actor_optimizer}
        if self.alpha_optimizer is not None:
            out["alpha"] = self.alpha_optimizer
        out.update({o.name: o.optimizer for o in self.objectives})
        return out

    def state_dict(self) -> dict[str, object]:
        state: dict[str, object] = {"num_updates": self.num_updates}
        state.update({f"{k}_optimizer": opt.state_dict() for k, opt in self.optimizers.items()})
        return state

    def load_state_dict(self, state: Mapping[str, object]) -> None:
        missing = [f"{k}_optimizer" for k in self.optimizers if f"{k}_optimizer" not in state]
        if missing:
            raise KeyError(f"updater state lacks {missing}; it holds {sorted(state)}")
        self.num_updates = int(state["num_updates"])
        for k, opt in self.optimizers.items():
            opt.load_state_dict(state[f"{k}_optimizer"])

    # ---------------------------------------------------------------------------- pieces
    def represent(self, batch: TensorDictBase, *, grad: bool = True) -> TensorDictBase:
        """Shallow copy of ``batch`` with the representation's features written (no graph if not ``grad``)."""
        td = batch.copy()
        if self.representation is None:
            return td
        with torch.set_grad_enabled(grad):
            self.representation(td)
        return td

    def _represent_observation(self, batch: TensorDictBase, *, grad: bool = False) -> TensorDictBase:
        """Features of the observation only (the actor loss and a non-target critic view read no next step)."""
        td = batch.copy()
        rep = self.representation
        if rep is None:
            return td
        with torch.set_grad_enabled(grad):
            (rep.module if isinstance(rep, TransitionRepresentation) else rep)(td)
        return td

    def _critic_loss(self, sampled: TensorDictBase):
        """(batch of steps 3-4, its represented td, L_Q, td_error) for one copy or for the critic views."""
        if self.critic_views is None:
            td = self.represent(sampled)
            td_critic = td if self.critic_trains_representation or self.representation is None else td.detach()
            loss_q, meta_q = self.loss.qvalue_v2_loss(td_critic)
            return sampled, td, loss_q, meta_q["td_error"].detach()
        batches = [v.augmentation(sampled.copy()) if v.augmentation is not None else sampled
                   for v in self.critic_views]
        tds = [self.represent(b) if v.target else self._represent_observation(b, grad=True)
               for b, v in zip(batches, self.critic_views)]
        tds_critic = tds if self.critic_trains_representation or self.representation is None else \
            [td.detach() for td in tds]
        loss_q, td_error = multiview_qvalue_loss(self.loss, tds_critic, self.critic_views)
        return batches[0], tds[0], loss_q, td_error

    def _check_finite(self, values: Mapping[str, torch.Tensor], n: int, applied: list[str]) -> None:
        flags = torch.stack([torch.isfinite(v.detach()).all() for v in values.values()])
        if bool(flags.all()):
            return
        bad = [k for k, ok in zip(values, flags.tolist()) if not ok]
        detail = ", ".join(f"{k}={values[k].detach().flatten()[:4].tolist()}" for k in bad)
        raise NonFiniteLossError(f"non-finite term(s) {bad} at update {n}: {detail}. Steps already applied in "
                                 f"this update: {applied or 'none'}; the failing step changed no parameter.")

    def _step(self, name: str, optimizer, loss: torch.Tensor | None, n: int, stats: dict, applied: list[str], *,
              retain_graph: bool = False, zero_grad: bool = True) -> None:
        """backward -> clip -> step of one optimizer; the caller has checked ``loss`` is finite (None: backward done)."""
        if loss is not None:
            if zero_grad:
                optimizer.zero_grad(set_to_none=True)
            loss.backward(retain_graph=retain_graph)
        if self.max_grad_norm is not None:
            norm = torch.nn.utils.clip_grad_norm_(_params(optimizer), self.max_grad_norm)
            self._check_finite({f"grad_norm_{name}": norm}, n, applied)
            stats[f"grad_norm_{name}"] = float(norm)
        optimizer.step()
        applied.append(name)

    def _objective_terms(self, objective: RepresentationObjective, td: TensorDictBase, n: int, applied: list[str]):
        out = objective.loss(td)  # (its output, its finite loss_* terms)
        terms = {k: v for k, v in out.items() if str(k).startswith("loss_")}
        self._check_finite(terms, n, applied)
        return out, terms

    # ---------------------------------------------------------------------------- update
    def update(self, batch: TensorDictBase) -> dict[str, object]:
        """One update in Algorithm 7's order; returns floats per term plus ``td_error`` (tensor ``[B]``)."""
        n = self.num_updates + 1
        do_actor = n % self.actor_update_every == 0
        sac, stats, applied = self.loss, {}, []
        for opt in self.optimizers.values():
            opt.zero_grad(set_to_none=True)
        sampled = self.augmentation(batch.copy()) if self.augmentation is not None else batch

        # 1.-2. represent, critic (line 12)
        sampled, td, loss_q, td_error = self._critic_loss(sampled)
        self._check_finite({"loss_qvalue": loss_q}, n, applied)
        # one_backward: the critic's backward carries the first objective's loss too (its gradient lands on the
        # objective's parameters only); else the critic's gradient on them waits for the objective's step
        first = self._objective_terms(self.objectives[0], td, n, applied) if self.one_backward else None
        keep_graph = bool(self.objectives) and not self._critic_moves_representation and first is None
        self._step("critic", self.critic_optimizer, loss_q if first is None else loss_q + sum(first[1].values()),
                   n, stats, applied, retain_graph=keep_graph)
        stats["loss_qvalue"] = float(loss_q.detach())

        # 3. model objectives (line 13), each on the representation as the previous steps left it; an
        # objective steps the parameters of its own optimizer (zero_grad=False: with the critic's gradient)
        for i, objective in enumerate(self.objectives):
            if i > 0 or self._critic_moves_representation:
                td = self.represent(sampled)  # the previous step moved parameters this graph was built from
            done = i == 0 and first is not None
            out, terms = first if done else self._objective_terms(objective, td, n, applied)
            self._step(objective.name, objective.optimizer, None if done else sum(terms.values()), n, stats,
                       applied, zero_grad=False)
            stats.update({str(k): float(v.detach()) for k, v in out.items() if v.numel() == 1})

        # 4. actor and temperature (lines 14-15) on the updated representation and critic
        if do_actor:
            moved = self.representation is not None and (self._critic_moves_representation or bool(self.objectives))
            td_actor = self._represent_observation(sampled) if moved else td.detach()
            loss_actor, meta_a = sac.actor_loss(td_actor)
            log_prob = meta_a["log_prob"]
            loss_alpha = sac_alpha_loss(sac, log_prob, td_actor)
            self._check_finite({"loss_actor": loss_actor, "loss_alpha": loss_alpha}, n, applied)
            # L_pi reads alpha detached and L_alpha reads log_prob detached (SACLoss): one backward of the sum gives
            # each optimizer exactly its own gradient (both were zeroed above; the critic's target runs without
            # graph, so no earlier step left one on the actor). A fixed alpha's L_alpha has no graph.
            (loss_actor + loss_alpha).backward()
            self._step("actor", self.actor_optimizer, None, n, stats, applied)
            if self.alpha_optimizer is not None:
                self._step("alpha", self.alpha_optimizer, None, n, stats, applied)
            stats.update(loss_actor=float(loss_actor.detach()), loss_alpha=float(loss_alpha.detach()),
                         alpha=float(sac.log_alpha.detach().exp()), entropy=float(-log_prob.detach().mean()))

        # 5. targets (line 16)
        self.target_updater.step()
        self.num_updates = n
        batch.set(sac.tensor_keys.priority, td_error)
        stats.update(td_error=td_error, actor_updated=do_actor, num_updates=n)
        return stats

