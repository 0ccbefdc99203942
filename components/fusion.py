r"""Fusion of unimodal Gaussian posteriors into a joint latent distribution (thesis §4.1.1, §4.4).

Every fusion module has the same call::

    dist = fusion(means, stds, embeddings=None)

``means`` and ``stds`` are ``[M, *batch, D]`` (``M`` modalities / experts, ``D`` latent dims, the
experts' diagonal Gaussians ``N(mu_i, diag(sigma_i^2))``) and ``embeddings`` is ``[M, *batch, E]``
(the feature-extractor outputs ``e_i``; only :class:`GPoE` reads them). The result is a
``torch.distributions`` object with ``batch_shape == batch`` and ``event_shape == (D,)``:

* :class:`GPoE`, :class:`PoE`, :class:`NaiveMean` return ``Independent(Normal(loc, scale), 1)``.
  ``Independent`` rather than a bare ``Normal`` because the latent is one random vector: ``log_prob``
  sums over ``D`` (what the reward/transition ELBO terms, eq. 4.12-4.14, need),
  ``kl_divergence`` between two fusion outputs is the full-vector KL, and the event shape agrees with
  the :class:`MoE` mixture, whose components must be whole vectors. ``dist.base_dist`` is the
  per-dimension ``Normal``; :meth:`GaussianFusion.loc_scale` gives the raw tensors (e.g. for a
  TorchRL ``TensorDictModule`` with ``out_keys=["loc", "scale"]``).
* :class:`MoE` returns a :class:`UniformMixture` (a ``MixtureSameFamily``), which has no
  reparameterised ``rsample``; its :meth:`UniformMixture.stratified_rsample` draws one
  reparameterised sample per expert, the MMVAE estimator used by eq. 4.15.

Choosing a fusion in a config needs no registry: the classes are the hydra ``_target_`` and all
share the keyword arguments ``latent_dim``, ``embedding_dim``, ``num_modalities`` (unused ones only
validate shapes), so a pipeline can call
``hydra.utils.instantiate(cfg.fusion, latent_dim=..., embedding_dim=..., num_modalities=...)`` for
any of ``peginsert.components.fusion.{GPoE,PoE,MoE,NaiveMean}``. The class attributes
``requires_embeddings`` and ``has_rsample`` tell the pipeline / loss what a fusion needs.

Numerics: the Gaussian products are computed in log-precision space. With
``log(lambda_i T_i) = log lambda_i - 2 log sigma_i`` the joint precision is
``exp(logsumexp_i(.))`` and the joint mean is a convex combination of the ``mu_i`` with weights
``softmax_i(.)``, so no precision is ever exponentiated on its own (no overflow for tiny sigma, no
division by a vanishing sum). Input stds are clamped to ``[min_std, max_std]`` (default
``[1e-6, 1e4]``) before the log so that 0 or inf stds cannot produce NaN.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from torch.distributions import Categorical, Independent, MixtureSameFamily, Normal
from torchrl.modules import MLP

__all__ = [
    "Fusion",
    "GaussianFusion",
    "GPoE",
    "PoE",
    "MoE",
    "NaiveMean",
    "UniformMixture",
    "ln_silu_mlp",
]


def ln_silu_mlp(in_features: int, hidden_sizes: Sequence[int], out_features: int | None = None) -> MLP:
    """``len(hidden_sizes)`` x (Linear -> LayerNorm -> SiLU) (thesis §4.1.3: every MVDeepMDP network), then a
    Linear head to ``out_features``; without ``out_features`` the last hidden layer is the output."""
    hidden = [int(h) for h in hidden_sizes]
    last = out_features is None
    if last and not hidden:
        raise ValueError("hidden_sizes must contain at least one layer")
    return MLP(in_features=int(in_features), out_features=hidden[-1] if last else int(out_features),
               num_cells=hidden[:-1] if last else hidden, activation_class=nn.SiLU, norm_class=nn.LayerNorm,
               norm_kwargs=[{"normalized_shape": h} for h in hidden], activate_last_layer=last)


class Fusion(nn.Module):
    """Base class: shared constructor arguments and input validation.

    Args:
        latent_dim: ``D``; if given, checked against ``means.shape[-1]``.
        embedding_dim: ``E``; if given, checked against ``embeddings.shape[-1]`` when embeddings are passed.
        num_modalities: ``M``; if given, checked against ``means.shape[0]``.
        min_std, max_std: clamp range of the input stds (keeps ``log`` finite).
    """

    #: whether ``forward`` needs ``embeddings``.
    requires_embeddings: bool = False
    #: whether the returned distribution supports a reparameterised ``rsample``.
    has_rsample: bool = True

    def __init__(
        self,
        *,
        latent_dim: int | None = None,
        embedding_dim: int | None = None,
        num_modalities: int | None = None,
        min_std: float = 1e-6,
        max_std: float = 1e4,
    ) -> None:
        super().__init__()
        if not 0.0 < min_std < max_std:
            raise ValueError(f"need 0 < min_std < max_std, got min_std={min_std}, max_std={max_std}")
        for name, value in (("latent_dim", latent_dim), ("embedding_dim", embedding_dim),
                            ("num_modalities", num_modalities)):
            if value is not None and value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        self.latent_dim = latent_dim
        self.embedding_dim = embedding_dim
        self.num_modalities = num_modalities
        self.min_std = float(min_std)
        self.max_std = float(max_std)

    def extra_repr(self) -> str:
        return (f"latent_dim={self.latent_dim}, embedding_dim={self.embedding_dim}, "
                f"num_modalities={self.num_modalities}, min_std={self.min_std:g}, max_std={self.max_std:g}")

    def _check(self, means: torch.Tensor, stds: torch.Tensor, embeddings: torch.Tensor | None) -> None:
        if means.shape != stds.shape:
            raise ValueError(f"means and stds must have the same shape [M, *batch, D], "
                             f"got means {tuple(means.shape)} and stds {tuple(stds.shape)}")
        if means.dim() < 2:
            raise ValueError(f"means/stds must be [M, *batch, D] (at least 2 dims), got {tuple(means.shape)}")
        if self.num_modalities is not None and means.shape[0] != self.num_modalities:
            raise ValueError(f"expected {self.num_modalities} modalities on dim 0, "
                             f"got means {tuple(means.shape)}")
        if self.latent_dim is not None and means.shape[-1] != self.latent_dim:
            raise ValueError(f"expected latent_dim {self.latent_dim} on the last dim, "
                             f"got means {tuple(means.shape)}")
        if embeddings is None:
            if self.requires_embeddings:
                raise ValueError(f"{type(self).__name__} needs embeddings [M, *batch, E]; got None "
                                 f"(means {tuple(means.shape)})")
            return
        if embeddings.dim() != means.dim() or embeddings.shape[:-1] != means.shape[:-1]:
            raise ValueError(f"embeddings must be [M, *batch, E] matching means [M, *batch, D], "
                             f"got embeddings {tuple(embeddings.shape)} and means {tuple(means.shape)}")
        if self.embedding_dim is not None and embeddings.shape[-1] != self.embedding_dim:
            raise ValueError(f"expected embedding_dim {self.embedding_dim} on the last dim, "
                             f"got embeddings {tuple(embeddings.shape)}")

    def _log_std(self, stds: torch.Tensor) -> torch.Tensor:
        return stds.clamp(self.min_std, self.max_std).log()


class GaussianFusion(Fusion):
    """Fusion whose result is a diagonal Gaussian ``Independent(Normal(loc, scale), 1)``."""

    def loc_scale(self, means: torch.Tensor, stds: torch.Tensor,
                  embeddings: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint ``(loc, scale)``, each ``[*batch, D]``."""
        self._check(means, stds, embeddings)
        return self._loc_scale(means, stds, embeddings)

    def _loc_scale(self, means, stds, embeddings):  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, means: torch.Tensor, stds: torch.Tensor,
                embeddings: torch.Tensor | None = None) -> Independent:
        loc, scale = self.loc_scale(means, stds, embeddings)
        return Independent(Normal(loc, scale), 1)


def _weighted_product(means: torch.Tensor, log_std: torch.Tensor,
                      log_weights: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Product of Gaussians with precisions ``lambda_i T_i`` (eq. 4.5/4.6; eq. 4.2/4.3 if no weights).

    ``a_i = log lambda_i - 2 log sigma_i`` = log of the weighted precision; then
    ``mu = sum_i softmax_i(a) mu_i`` and ``log sigma = -0.5 logsumexp_i(a)``.
    """
    log_prec = -2.0 * log_std
    if log_weights is not None:
        log_prec = log_prec + log_weights
    mix = torch.softmax(log_prec, dim=0)
    loc = (mix * means).sum(0)
    scale = torch.exp(-0.5 * torch.logsumexp(log_prec, dim=0))
    return loc, scale


class GPoE(GaussianFusion):
    r"""Generalised product of experts with learned per-dimension weights (eq. 4.4-4.6).

    .. math::
        \mu_{gPoE} = \Big(\sum_i \mu_i \lambda_i T_i\Big)\Big(\sum_i \lambda_i T_i\Big)^{-1},\qquad
        \Sigma_{gPoE} = \Big(\sum_i \lambda_i T_i\Big)^{-1},\qquad T_i = \Sigma_i^{-1},

    with :math:`\lambda = \mathrm{softmax}_i(f_{gPoE}(\mathbf E))` taken across modalities for each
    latent dimension, so :math:`\sum_i \lambda_i = 1` (avoids the "veto" of one confident expert).

    The weight net :math:`f_{gPoE}` is, as in §4.1.3, one network of ``num_layers`` dense layers of
    ``hidden_dim`` (1024) with LayerNorm + SiLU, followed by a linear head.

    ``weight_input="joint"`` (default): the net reads the concatenated embeddings
    ``[e_1, ..., e_M]`` and outputs all ``M x D`` logits. This is the thesis' :math:`f_{gPoE}(\mathbf E)`
    of the *set* E (§4.1.1): the weight of one modality may depend on the evidence of the others
    (e.g. trust force/torque more when the camera embedding looks unusual).
    ``weight_input="per_modality"``: one shared net maps each ``e_i`` to its own ``D`` logits
    (interaction only through the softmax); parameter count independent of ``M``, for ablations.

    The embeddings are not detached: the thesis shares the encoders' feature extractors with
    :math:`f_{gPoE}`, so its gradient trains them too. For the joint transition (§4.1.3) build a
    second ``GPoE``: its weight net must not be shared.

    Args:
        latent_dim: ``D``.
        embedding_dim: ``E`` (dim of each ``e_i``).
        num_modalities: ``M``.
        hidden_dim: width of the weight net's hidden layers.
        num_layers: number of hidden layers.
        weight_input: ``"joint"`` or ``"per_modality"`` (see above).
        min_std, max_std: clamp range of input stds.
    """

    requires_embeddings = True

    def __init__(
        self,
        *,
        latent_dim: int,
        embedding_dim: int,
        num_modalities: int,
        hidden_dim: int = 1024,
        num_layers: int = 2,
        weight_input: Literal["joint", "per_modality"] = "joint",
        min_std: float = 1e-6,
        max_std: float = 1e4,
    ) -> None:
        super().__init__(latent_dim=latent_dim, embedding_dim=embedding_dim,
                         num_modalities=num_modalities, min_std=min_std, max_std=max_std)
        if num_layers < 0:
            raise ValueError(f"num_layers must be >= 0, got {num_layers}")
        hidden = [hidden_dim] * num_layers
        if weight_input == "joint":
            self.weight_net = ln_silu_mlp(num_modalities * embedding_dim, hidden, num_modalities * latent_dim)
        elif weight_input == "per_modality":
            self.weight_net = ln_silu_mlp(embedding_dim, hidden, latent_dim)
        else:
            raise ValueError(f"weight_input must be 'joint' or 'per_modality', got {weight_input!r}")
        self.weight_input = weight_input
        self.hidden_dim = hidden_dim
        self.num_layers = num_layers

    def _check_embeddings(self, embeddings: torch.Tensor) -> None:
        if (embeddings.dim() < 2 or embeddings.shape[0] != self.num_modalities
                or embeddings.shape[-1] != self.embedding_dim):
            raise ValueError(f"embeddings must be [M={self.num_modalities}, *batch, E={self.embedding_dim}], "
                             f"got {tuple(embeddings.shape)}")

    def weight_logits(self, embeddings: torch.Tensor) -> torch.Tensor:
        """Unnormalised weights ``[M, *batch, D]``."""
        self._check_embeddings(embeddings)
        if self.weight_input == "per_modality":
            return self.weight_net(embeddings)
        m = self.num_modalities
        flat = embeddings.movedim(0, -2).flatten(-2)  # [*batch, M*E]
        return self.weight_net(flat).unflatten(-1, (m, self.latent_dim)).movedim(-2, 0)

    def log_weights(self, embeddings: torch.Tensor) -> torch.Tensor:
        """``log lambda``, ``[M, *batch, D]`` (log-softmax across modalities)."""
        return torch.log_softmax(self.weight_logits(embeddings), dim=0)

    def weights(self, embeddings: torch.Tensor) -> torch.Tensor:
        """``lambda``, ``[M, *batch, D]``; sums to 1 over dim 0 for every latent dimension."""
        return torch.softmax(self.weight_logits(embeddings), dim=0)

    def _loc_scale(self, means, stds, embeddings):
        return _weighted_product(means, self._log_std(stds), self.log_weights(embeddings))

    def loc_scale_fixed_weights(self, means: torch.Tensor, stds: torch.Tensor,
                                embeddings: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`loc_scale` with ``lambda`` held constant: the same values, but no gradient reaches the weight
        net (nor the embeddings through it); the experts' means and stds still receive theirs."""
        self._check(means, stds, embeddings)
        return _weighted_product(means, self._log_std(stds), self.log_weights(embeddings).detach())

    def extra_repr(self) -> str:
        return super().extra_repr() + f", weight_input={self.weight_input!r}"


class PoE(GaussianFusion):
    r"""Product of Gaussian experts (eq. 4.1-4.3; MVAE, Wu & Goodman).

    .. math::
        \mu_{PoE} = \Big(\sum_i \mu_i T_i\Big)\Big(\sum_i T_i\Big)^{-1},\qquad
        \Sigma_{PoE} = \Big(\sum_i T_i\Big)^{-1},\qquad T_i = \Sigma_i^{-1}.

    ``prior_expert=True`` adds the MVAE prior expert :math:`\mathcal N(0, I)` to the product
    (one more term with :math:`\mu=0, T=1`). Default ``False``: the thesis' PoE (§4.4) is gPoE with
    equal weights and no prior. ``embeddings`` are accepted (same call as :class:`GPoE`) and ignored
    except for shape validation.
    """

    def __init__(
        self,
        *,
        prior_expert: bool = False,
        latent_dim: int | None = None,
        embedding_dim: int | None = None,
        num_modalities: int | None = None,
        min_std: float = 1e-6,
        max_std: float = 1e4,
    ) -> None:
        super().__init__(latent_dim=latent_dim, embedding_dim=embedding_dim,
                         num_modalities=num_modalities, min_std=min_std, max_std=max_std)
        self.prior_expert = bool(prior_expert)

    def _loc_scale(self, means, stds, embeddings):
        log_std = self._log_std(stds)
        if self.prior_expert:
            zero = means.new_zeros((1, *means.shape[1:]))
            means = torch.cat([means, zero], 0)
            log_std = torch.cat([log_std, zero], 0)  # log 1 = 0
        return _weighted_product(means, log_std, None)

    def extra_repr(self) -> str:
        return super().extra_repr() + f", prior_expert={self.prior_expert}"


class NaiveMean(GaussianFusion):
    r"""Naive fusion: average means and average variances (eq. 4.16-4.18).

    .. math::
        \mu_{naive} = \frac1M\sum_i \mu_i,\qquad \Sigma_{naive} = \frac1M\sum_i \Sigma_i,\qquad
        \mathbf z_{naive}\sim\mathcal N(\mu_{naive}, \Sigma_{naive}).

    Variances are averaged as ``exp(logsumexp(2 log sigma_i) - log M)`` (no overflow of sigma^2).
    """

    def _loc_scale(self, means, stds, embeddings):
        log_var = torch.logsumexp(2.0 * self._log_std(stds), dim=0) - math.log(means.shape[0])
        return means.mean(0), torch.exp(0.5 * log_var)


class UniformMixture(MixtureSameFamily):
    """``MixtureSameFamily`` over diagonal-Gaussian experts, with per-expert reparameterised sampling.

    ``component_distribution`` is ``Independent(Normal(loc, scale), 1)`` with batch
    ``[*batch, M]``. ``rsample`` is not available (sampling the mixture index is discrete; torch
    raises ``NotImplementedError``); ``sample`` works without gradient.
    """

    @property
    def experts(self) -> Independent:
        """The M experts in the fusion input layout: batch ``[M, *batch]``, event ``(D,)``."""
        base = self.component_distribution.base_dist
        return Independent(Normal(base.loc.movedim(-2, 0), base.scale.movedim(-2, 0)), 1)

    def stratified_rsample(self, sample_shape: Sequence[int] = ()) -> torch.Tensor:
        """One reparameterised sample from each expert: ``[*sample_shape, M, *batch, D]``.

        This is the MMVAE stratified estimator: with uniform mixture weights,
        ``E_{z~q_MoE}[f(z)] = 1/M sum_i E_{z~q_i}[f(z)]``, so averaging ``f`` over the expert dim
        (dim ``len(sample_shape)``) gives an unbiased, reparameterised estimate (eq. 4.15).
        """
        return self.experts.rsample(torch.Size(sample_shape))


class MoE(Fusion):
    r"""Uniform mixture of the M experts (MMVAE, Shi et al.; thesis eq. 4.15).

    .. math::
        q_{MoE}(\mathbf z\mid\mathbf X) = \frac1M\sum_i q_i(\mathbf z\mid\mathbf x_i)

    Returns a :class:`UniformMixture`: ``log_prob(z)`` is ``logsumexp_i log q_i(z) - log M``
    (event = the whole ``D``-vector), and ``stratified_rsample()`` gives ``[M, *batch, D]``, one
    reparameterised sample per expert. Eq. 4.15 averages the per-expert terms over ``i``: use
    ``dist.stratified_rsample()`` for the reward term and ``dist.experts`` (batch ``[M, *batch]``) for
    per-expert KLs. ``embeddings`` are ignored except for shape validation.
    """

    has_rsample = False

    def forward(self, means: torch.Tensor, stds: torch.Tensor,
                embeddings: torch.Tensor | None = None) -> UniformMixture:
        self._check(means, stds, embeddings)
        scale = self._log_std(stds).exp()
        components = Independent(Normal(means.movedim(0, -2), scale.movedim(0, -2)), 1)
        mixture = Categorical(logits=means.new_zeros(components.batch_shape))
        return UniformMixture(mixture, components)
