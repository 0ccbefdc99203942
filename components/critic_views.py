r"""Several augmented views of one sampled batch in SAC's critic loss (DrQ's K/M averaging, SVEA's mixing).

Each :class:`CriticView` is a copy of the sampled batch (after the updater's base augmentation) through its
own augmentation. With views ``v = 1..V``, loss weights ``w_v`` and the target views ``T`` (those whose next
observation enters the target)::

    y_v    = r + gamma (1 - d) [ min_j Qbar_j(z'_v, a'_v) - alpha log pi(a'_v | z'_v) ],   a'_v ~ pi(. | z'_v)
    ybar   = 1/|T| sum_{v in T} y_v                                                     (target, no gradient)
    L_Q    = sum_v w_v * E_b[ sum_j (Q_j(z_v, a) - ybar)^2 ]                            (SACLoss' l2, summed over j)

* DrQ (Kostrikov et al. 2020, eq. 3/Alg. 1): ``K = M`` independent random shifts of obs and next obs,
  ``T`` = every view, ``w_v = 1/M``.
* SVEA (Hansen et al. 2021, eq. 7): view 1 the shifted batch (``w = alpha``, the only target view), view 2
  the same batch with random convolution on the observation (``w = beta``, never in the target).

One view with weight 1 is ``SACLoss.qvalue_v2_loss`` (the updater then takes its own path; the test
``test_one_view_equals_sac_qvalue_loss`` checks the two agree bitwise). The priorities' ``td_error`` is the
loss-weighted mean over views of ``max_j |Q_j(z_v, a) - ybar|``.

TorchRL exposes the critic loss with its own target only; the target and the ensemble evaluation come from
:mod:`.sac_private`, the one wrapper of SACLoss' private members, guarded by that test.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.objectives import SACLoss
from torchrl.objectives.utils import distance_loss

from .sac_private import critic_predictions, critic_target, priority_weight, reduce_loss

__all__ = ["CriticView", "check_views", "multiview_qvalue_loss"]


@dataclass
class CriticView:
    """One copy of the sampled batch in the critic loss.

    Attributes:
        augmentation: callable on the batch (a TorchRL Transform), None: the batch as the base augmentation
            left it.
        weight: ``w_v`` of its critic term (>= 0).
        target: its next observation enters the averaged target ``ybar``. View 0 must be a target view: it is
            the batch the representation objectives and the actor see.
    """

    augmentation: Callable[[TensorDictBase], TensorDictBase] | None = None
    weight: float = 1.0
    target: bool = True


def check_views(views: Sequence[CriticView]) -> list[CriticView]:
    """The views as a list, or a ValueError naming what is wrong."""
    views = list(views)
    if not views:
        raise ValueError("critic_views must hold at least one CriticView (or be None)")
    weights = [float(v.weight) for v in views]
    if any(not w >= 0 for w in weights) or sum(weights) <= 0:
        raise ValueError(f"critic view weights must be >= 0 with a positive sum, got {weights}")
    if not views[0].target:
        raise ValueError("critic view 0 must be a target view (target=True): the objectives and the actor read it")
    return views


def multiview_qvalue_loss(loss: SACLoss, tds: Sequence[TensorDictBase],
                          views: Sequence[CriticView]) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L_Q, td_error [B])`` over the represented views ``tds`` (module docstring); priority weights of the
    sampled batch (``priority_weight``, view 0) weight every term, as in ``qvalue_v2_loss``."""
    if len(tds) != len(views):
        raise ValueError(f"got {len(tds)} represented views for {len(views)} CriticViews")
    priority = priority_weight(loss, tds[0])
    targets = [critic_target(loss, td) for td, v in zip(tds, views) if v.target]
    target = targets[0] if len(targets) == 1 else torch.stack(targets).mean(0)
    total, error, weight_sum = None, None, 0.0
    for td, view in zip(tds, views):
        w = float(view.weight)
        if w == 0:
            continue  # a target-only view (DrQ with K > M)
        pred = critic_predictions(loss, td)
        term = distance_loss(pred, target.expand_as(pred), loss_function=loss.loss_function).sum(0)
        term = reduce_loss(loss, term, td, priority)
        err = (pred - target).abs().detach().max(0)[0]
        total = w * term if total is None else total + w * term
        error = w * err if error is None else error + w * err
        weight_sum += w
    return total, error / weight_sum
