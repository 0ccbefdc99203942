"""Every private TorchRL ``SACLoss`` member the project uses (torchrl 0.14.1), in one place.

TorchRL exposes SAC's alpha loss unreduced and its critic loss only with its own single target; DrQ / SVEA
need the target and the ensemble's predictions separately, and the updater needs the reductions with the
replay's priority weights. The guards that fail loudly when an upgrade changes these:
``tests/test_offpolicy_update.py`` (``sac_alpha_loss`` against ``SACLoss.forward``) and ``tests/test_drq_svea.py``
(``test_one_view_equals_sac_qvalue_loss``: one critic view equals ``qvalue_v2_loss`` bitwise).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import SACLoss

__all__ = ["critic_predictions", "critic_target", "priority_weight", "reduce_loss"]


def priority_weight(loss: SACLoss, tensordict: TensorDictBase) -> torch.Tensor | None:
    """The sampled batch's importance weights (``priority_weight``), or None without prioritized replay."""
    return loss._maybe_get_priority_weight(tensordict)


def reduce_loss(loss: SACLoss, term: torch.Tensor, tensordict: TensorDictBase,
                weights: torch.Tensor | None) -> torch.Tensor:
    """``term`` reduced as ``SACLoss.forward`` reduces it (mean, weighted by ``weights``)."""
    return loss._reduce_loss(term, tensordict=tensordict, weights=weights)


def critic_target(loss: SACLoss, tensordict: TensorDictBase) -> torch.Tensor:
    """SAC's soft target ``r + gamma (1 - d) [min_j Qbar_j(s', a') - alpha log pi(a'|s')]``, ``[B]``, no grad."""
    return loss._compute_target_v2(tensordict)


def critic_predictions(loss: SACLoss, tensordict: TensorDictBase) -> torch.Tensor:
    """``Q_j(s, a)`` of every critic of the ensemble, ``[num_q, B]`` (as ``qvalue_v2_loss`` computes it)."""
    td = tensordict.select(*loss.qvalue_network.in_keys, strict=False)
    out = loss._vmap_qnetworkN0(td, loss.qvalue_network_params)
    return out.get(loss.tensor_keys.state_action_value).squeeze(-1)
