r"""Multimodal Variational DeepMDP model (thesis §4.1, Fig. 4.1, Table A.2).

Per modality ``i = 1..M`` (stacking order = the encoder's ``in_keys``: image keys, then state keys)::

    q_i(z_t^i | x_t^i)            = N(mu_i, sigma_i)           MultimodalEncoder with heads (encoders.py)
    q(z_t^joint | X_t)            = fusion(mu, sigma, e)       GPoE / PoE / MoE / NaiveMean (fusion.py)
    p_i(z_{t+1}^i | z_t^i, a_t)   = N(mu~_i, sigma~_i)         LatentTransition, one per modality
    p(z_{t+1}^joint | Z_t, a_t)   = transition_fusion(mu~, sigma~, h~)
                                    (same fusion class, its *own* weight net; embeddings = the
                                    transition models' last hidden features h~_i)
    p(r_t | z, a_t)               = N(f_r(z, a_t), 0.2^2)       RewardDecoder, shared by all z^i and z^joint

Ablation ``joint_transition="feedforward"`` (thesis eq. 4.20, "no gPoE joint transition"):
``p(z_{t+1}^joint | z_t^joint, a_t)`` is one Gaussian MLP on ``[z_t^joint, a_t]`` instead.

All networks are ``num_layers x (Linear -> LayerNorm -> SiLU)`` (2 x 512) followed by the Gaussian
head of :func:`~peginsert.components.encoders.gaussian_head` (softplus std + ``min_std``), "the design
of the encoder models for state-based modalities" (§4.1.3). Every parameter of :class:`MVDeepMDP`
belongs to the representation ``Phi`` of eq. 4.14 (trained by AdamW 3e-4, wd 0.01); the SAC heads
live in :mod:`peginsert.components.sac` and read the ``z_joint`` key written by
:meth:`MVDeepMDP.policy_module` (collection) or :func:`write_latent_state` (updates).

One encoder forward per time step: :meth:`MVDeepMDP.encode` returns a :class:`LatentState` (view
means/stds/embeddings, view samples ``z_t^i`` and the fused ``z_t^joint``), which the ELBO
(:mod:`peginsert.components.elbo_loss`) and SAC share; :func:`write_latent_state` /
:func:`read_latent_state` store it in a TensorDict (modality axis at -2: ``[*B, M, D]``: a TensorDict's
entries start with its batch dims).

Sampling: ``encode(sample=True)`` draws reparameterised samples (eq. 4.7; for :class:`MoE` one sample
per expert = the stratified sample of eq. 4.15, and ``z_joint`` picks one expert's sample per batch
element, a pathwise sample of the mixture); ``sample=False`` uses the means (mixture mean for MoE).
:meth:`MVDeepMDP.policy_module` samples under TorchRL's RANDOM exploration and uses the mean under
DETERMINISTIC / MODE / MEAN (evaluation).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase
from tensordict.nn.probabilistic import interaction_type
from torch import nn
from torch.distributions import Distribution, Independent, Normal

from peginsert.envs.mdp import CAMERA_KEYS

from .encoders import THESIS_IMAGE_CHANNELS, MultimodalEncoder, gaussian_head, make_multimodal_encoder
from .fusion import GPoE, MoE, NaiveMean, PoE, UniformMixture, ln_silu_mlp

__all__ = [
    "REWARD_STD",
    "GaussianMLP",
    "LatentTransition",
    "MultimodalLatentTransition",
    "RewardDecoder",
    "LatentState",
    "MVDeepMDP",
    "MVDeepMDPPolicyModule",
    "MVDeepMDPRepresentation",
    "LATENT_STATE_KEYS",
    "diag_gaussian_kl",
    "gaussian_nll",
    "make_transition_fusion",
    "make_fusion",
    "make_mvdeepmdp",
    "write_latent_state",
    "read_latent_state",
]

#: Reward decoder standard deviation (thesis §4.1.4, Table A.2).
REWARD_STD = 0.2
_LOG_2PI = math.log(2.0 * math.pi)


# --------------------------------------------------------------------------------------------------
# closed forms
# --------------------------------------------------------------------------------------------------


def gaussian_nll(x: torch.Tensor, mean: torch.Tensor, std: float | torch.Tensor) -> torch.Tensor:
    r"""Elementwise ``-log N(x | mean, std^2) = 0.5 ((x - mean)/std)^2 + log std + 0.5 log 2 pi``."""
    std = torch.as_tensor(std, dtype=mean.dtype, device=mean.device)
    return 0.5 * ((x - mean) / std) ** 2 + std.log() + 0.5 * _LOG_2PI


def diag_gaussian_kl(
    loc_q: torch.Tensor,
    scale_q: torch.Tensor,
    loc_p: torch.Tensor,
    scale_p: torch.Tensor,
    *,
    min_std: float = 1e-6,
    max_std: float = 1e4,
) -> torch.Tensor:
    r"""``KL(N(loc_q, diag scale_q^2) || N(loc_p, diag scale_p^2))`` summed over the last dim.

    .. math:: \sum_d \log\frac{\sigma_p}{\sigma_q} + \frac{\sigma_q^2 + (\mu_q-\mu_p)^2}{2\sigma_p^2} - \frac12

    computed as ``log s_p - log s_q + 0.5 (s_q/s_p)^2 + 0.5 ((mu_q - mu_p)/s_p)^2 - 0.5`` with the
    stds clamped to ``[min_std, max_std]`` (the fusion modules' clamp), so no variance is formed on
    its own: finite in float32 for stds in ``[1e-4, 1e2]`` and any reasonable means.
    """
    sq = scale_q.clamp(min_std, max_std)
    sp = scale_p.clamp(min_std, max_std)
    kl = sp.log() - sq.log() + 0.5 * (sq / sp) ** 2 + 0.5 * ((loc_q - loc_p) / sp) ** 2 - 0.5
    return kl.sum(-1)


# --------------------------------------------------------------------------------------------------
# networks
# --------------------------------------------------------------------------------------------------


class GaussianMLP(nn.Module):
    r"""``h = MLP_{LN+SiLU}(x)``, ``(mu, sigma) = gaussian_head(h)``; ``forward`` -> ``(mu, sigma, h)``."""

    def __init__(
        self, *, in_features: int, latent_dim: int = 128, hidden_sizes: Sequence[int] = (512, 512), min_std: float = 0.1
    ) -> None:
        super().__init__()
        self.mlp = ln_silu_mlp(in_features, hidden_sizes)
        self.hidden_dim = int(self.mlp.out_features)
        self.head = gaussian_head(self.hidden_dim, latent_dim, min_std)
        self.in_features = int(in_features)
        self.latent_dim = int(latent_dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if x.shape[-1] != self.in_features:
            raise ValueError(f"expected {self.in_features} input features, got shape {tuple(x.shape)}")
        h = self.mlp(x)
        mean, std = self.head(h)
        return mean, std, h


class LatentTransition(GaussianMLP):
    r"""One modality's latent transition ``p_i(z_{t+1}^i | z_t^i, a_t)`` on ``[z, a]``."""

    def __init__(self, *, latent_dim: int = 128, action_dim: int, **kwargs) -> None:
        super().__init__(in_features=int(latent_dim) + int(action_dim), latent_dim=latent_dim, **kwargs)
        self.action_dim = int(action_dim)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, ...]:  # type: ignore[override]
        return super().forward(torch.cat([z, action.to(z.dtype)], dim=-1))


class MultimodalLatentTransition(nn.Module):
    """``M`` independent :class:`LatentTransition` s (§4.1.3: "transition models are independent").

    ``forward(z [M, *B, D], action [*B, A])`` -> ``means, stds [M, *B, D]``, ``hidden [M, *B, H]``.
    """

    def __init__(
        self,
        *,
        keys: Sequence[str],
        latent_dim: int = 128,
        action_dim: int,
        hidden_sizes: Sequence[int] = (512, 512),
        **head_kwargs,
    ) -> None:
        super().__init__()
        self.keys = list(keys)
        if not self.keys:
            raise ValueError("need at least one modality")
        self.transitions = nn.ModuleDict(
            {
                k: LatentTransition(
                    latent_dim=latent_dim, action_dim=action_dim, hidden_sizes=hidden_sizes, **head_kwargs
                )
                for k in self.keys
            }
        )
        self.latent_dim = int(latent_dim)
        self.action_dim = int(action_dim)
        self.hidden_dim = int(tuple(hidden_sizes)[-1])

    def forward(
        self, z: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if z.shape[0] != len(self.keys):
            raise ValueError(f"expected {len(self.keys)} modalities on dim 0, got z {tuple(z.shape)}")
        outs = [self.transitions[k](z[i], action) for i, k in enumerate(self.keys)]
        means, stds, hidden = (torch.stack(t, dim=0) for t in zip(*outs))
        return means, stds, hidden


class RewardDecoder(nn.Module):
    r"""Shared reward model ``p(r_t | z, a_t) = N(f_r([z, a_t]), sigma^2)``, ``sigma = 0.2`` fixed.

    ``forward(z [*B, D], action [*B, A])`` -> predicted mean ``[*B, 1]``; leading dims of ``z``
    beyond those of ``action`` (e.g. the modality axis ``[M, *B, D]``) broadcast.
    """

    def __init__(
        self,
        *,
        latent_dim: int = 128,
        action_dim: int,
        hidden_sizes: Sequence[int] = (512, 512),
        std: float = REWARD_STD,
    ) -> None:
        super().__init__()
        if not std > 0:
            raise ValueError(f"reward std must be > 0, got {std}")
        self.mlp = ln_silu_mlp(int(latent_dim) + int(action_dim), hidden_sizes)
        self.out = nn.Linear(self.mlp.out_features, 1)
        self.std = float(std)
        self.latent_dim = int(latent_dim)
        self.action_dim = int(action_dim)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        action = action.to(z.dtype).expand(*z.shape[:-1], action.shape[-1])
        return self.out(self.mlp(torch.cat([z, action], dim=-1)))

    def nll(self, mean: torch.Tensor, reward: torch.Tensor) -> torch.Tensor:
        """Elementwise ``-log p(r | .)`` of predicted ``mean`` ``[..., 1]`` (summed over the last dim)."""
        return gaussian_nll(reward.to(mean.dtype), mean, self.std).sum(-1)


# --------------------------------------------------------------------------------------------------
# fusion helpers
# --------------------------------------------------------------------------------------------------

_FUSIONS = {"gpoe": GPoE, "poe": PoE, "moe": MoE, "naive": NaiveMean, "naive_mean": NaiveMean}


def make_fusion(name: str, *, latent_dim: int, embedding_dim: int, num_modalities: int, **kwargs):
    """Fusion by name: ``"gpoe"``, ``"poe"``, ``"moe"``, ``"naive"`` (extra kwargs to the class)."""
    try:
        cls = _FUSIONS[name.lower()]
    except KeyError:
        raise ValueError(f"unknown fusion {name!r}; choose from {sorted(_FUSIONS)}") from None
    return cls(latent_dim=latent_dim, embedding_dim=embedding_dim, num_modalities=num_modalities, **kwargs)


def make_transition_fusion(fusion: nn.Module, *, embedding_dim: int) -> nn.Module:
    """A fresh instance of ``fusion`` 's class for the joint transition (own, newly initialised weights).

    §4.1.3: "the gPoE estimator's parameters are not shared with the encoder networks". Same
    hyper-parameters as ``fusion`` except ``embedding_dim`` (the transition models' hidden size).
    Unknown fusion classes are deep-copied and every submodule with ``reset_parameters`` re-drawn
    (then ``embedding_dim`` must be unchanged).
    """
    common = dict(
        latent_dim=fusion.latent_dim,
        embedding_dim=embedding_dim,
        num_modalities=fusion.num_modalities,
        min_std=fusion.min_std,
        max_std=fusion.max_std,
    )
    if type(fusion) is GPoE:
        return GPoE(
            hidden_dim=fusion.hidden_dim,
            num_layers=fusion.num_layers,
            weight_input=fusion.weight_input,
            **common,
        )
    if type(fusion) is PoE:
        return PoE(prior_expert=fusion.prior_expert, **common)
    if type(fusion) in (MoE, NaiveMean):
        return type(fusion)(**common)
    if getattr(fusion, "embedding_dim", None) not in (None, embedding_dim):
        raise ValueError(
            f"cannot re-build {type(fusion).__name__} for embedding_dim={embedding_dim}; pass transition_fusion"
        )
    clone = copy.deepcopy(fusion)
    for m in clone.modules():
        if hasattr(m, "reset_parameters"):
            m.reset_parameters()
    return clone


# --------------------------------------------------------------------------------------------------
# latent state
# --------------------------------------------------------------------------------------------------


@dataclass
class LatentState:
    """Representation of one time step (fusion input layout, modality axis first).

    Attributes:
        view_loc, view_scale: ``[M, *B, D]`` unimodal posteriors ``q_i(z^i | x^i)``.
        view_embedding: ``[M, *B, E]`` the encoders' embeddings ``e_i`` (gPoE weight-net input).
        z_views: ``[M, *B, D]`` reparameterised samples ``z^i ~ q_i`` (means if not sampled).
        joint_loc, joint_scale: ``[*B, D]`` the fused Gaussian (for :class:`MoE`: the mixture's
            mean and std, diagnostics only; the loss rebuilds the mixture from the views).
        z_joint: ``[*B, D]`` sample of ``q(z^joint | X)`` (mean if not sampled), what SAC reads.
    """

    view_loc: torch.Tensor
    view_scale: torch.Tensor
    view_embedding: torch.Tensor
    z_views: torch.Tensor
    joint_loc: torch.Tensor
    joint_scale: torch.Tensor
    z_joint: torch.Tensor

    def detach(self) -> LatentState:
        return LatentState(**{f.name: getattr(self, f.name).detach() for f in fields(self)})


#: field -> default TensorDict key; the ``[M, *B, F]`` fields are stored as ``[*B, M, F]``.
LATENT_STATE_KEYS: dict[str, str] = {
    "view_loc": "view_loc",
    "view_scale": "view_scale",
    "view_embedding": "view_embedding",
    "z_views": "z_views",
    "joint_loc": "joint_loc",
    "joint_scale": "joint_scale",
    "z_joint": "z_joint",
}
_STACKED = ("view_loc", "view_scale", "view_embedding", "z_views")


def write_latent_state(
    td: TensorDictBase, state: LatentState, keys: Mapping[str, object] | None = None
) -> TensorDictBase:
    """Store ``state`` in ``td`` (in place) under ``keys`` (field -> key, default :data:`LATENT_STATE_KEYS`)."""
    keys = {**LATENT_STATE_KEYS, **dict(keys or {})}
    for f in fields(state):
        value = getattr(state, f.name)
        td.set(keys[f.name], value.movedim(0, -2) if f.name in _STACKED else value)
    return td


def read_latent_state(td: TensorDictBase, keys: Mapping[str, object] | None = None) -> LatentState:
    """Inverse of :func:`write_latent_state`."""
    keys = {**LATENT_STATE_KEYS, **dict(keys or {})}
    values = {}
    for f in fields(LatentState):
        v = td.get(keys[f.name])
        values[f.name] = v.movedim(-2, 0) if f.name in _STACKED else v
    return LatentState(**values)


# --------------------------------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------------------------------


class MVDeepMDP(nn.Module):
    r"""Encoders + fusion + per-modality transitions + joint transition + shared reward decoder.

    Args:
        encoder: :class:`~peginsert.components.encoders.MultimodalEncoder` with Gaussian heads (means/stds
            ``[M, *B, D]``, embeddings ``[M, *B, E]``); it pixel-scales raw uint8 ``[*B, H, W, C]`` frames itself
            (float ``[*B, C, H, W]`` pass), so the replay buffer keeps uint8 frames.
        fusion: encoder-side fusion ``q(z^joint | X)`` (GPoE, PoE, MoE, NaiveMean or compatible).
        action_dim: ``dim(A)``.
        transition_hidden: hidden sizes of each :class:`LatentTransition` (2 x 512).
        reward_hidden: hidden sizes of the :class:`RewardDecoder` (2 x 512).
        reward_std: reward decoder sigma (0.2).
        joint_transition: ``"fusion"`` (thesis: fusion of the unimodal transitions with its own
            weights) or ``"feedforward"`` (ablation eq. 4.20: a :class:`GaussianMLP` on ``[z^joint, a]``).
        transition_fusion: explicit fusion for the joint transition; default a fresh instance of
            ``fusion`` 's class (:func:`make_transition_fusion`) with ``embedding_dim`` = the
            transitions' hidden size. Must not be ``fusion`` itself.
        joint_transition_hidden: hidden sizes of the feed-forward joint transition (2 x 512).
        min_std: sigma floor of the transition models' Gaussian heads (as the encoders').
    """

    def __init__(
        self,
        *,
        encoder: MultimodalEncoder,
        fusion: nn.Module,
        action_dim: int,
        transition_hidden: Sequence[int] = (512, 512),
        reward_hidden: Sequence[int] = (512, 512),
        reward_std: float = REWARD_STD,
        joint_transition: Literal["fusion", "feedforward"] = "fusion",
        transition_fusion: nn.Module | None = None,
        joint_transition_hidden: Sequence[int] = (512, 512),
        min_std: float = 0.1,
    ) -> None:
        super().__init__()
        if joint_transition not in ("fusion", "feedforward"):
            raise ValueError(f"joint_transition must be 'fusion' or 'feedforward', got {joint_transition!r}")
        self.encoder = encoder
        self.fusion = fusion
        keys = list(encoder.in_keys)
        self.latent_dim = int(encoder.latent_dim)
        self.action_dim = int(action_dim)
        head = dict(min_std=min_std)
        self.transition = MultimodalLatentTransition(
            keys=keys,
            latent_dim=self.latent_dim,
            action_dim=self.action_dim,
            hidden_sizes=transition_hidden,
            **head,
        )
        self.reward_decoder = RewardDecoder(
            latent_dim=self.latent_dim, action_dim=self.action_dim, hidden_sizes=reward_hidden, std=reward_std
        )
        self.joint_transition_type = joint_transition
        if joint_transition == "fusion":
            if transition_fusion is None:
                transition_fusion = make_transition_fusion(fusion, embedding_dim=self.transition.hidden_dim)
            if transition_fusion is fusion:
                raise ValueError("transition_fusion must be a separate instance (its own weight net, §4.1.3)")
            self.transition_fusion: nn.Module | None = transition_fusion
            self.joint_transition: GaussianMLP | None = None
        else:
            self.transition_fusion = None
            self.joint_transition = GaussianMLP(
                in_features=self.latent_dim + self.action_dim,
                latent_dim=self.latent_dim,
                hidden_sizes=joint_transition_hidden,
                **head,
            )

    # ------------------------------------------------------------------ properties
    @property
    def in_keys(self) -> list[str]:
        """Observation keys read by :meth:`encode` (= modality order)."""
        return list(self.encoder.in_keys)

    @property
    def num_modalities(self) -> int:
        return len(self.encoder.in_keys)

    @property
    def is_mixture(self) -> bool:
        """True for fusions without a reparameterised joint sample (MoE, eq. 4.15)."""
        return not getattr(self.fusion, "has_rsample", True)

    # ------------------------------------------------------------------ representation
    def _inputs(self, obs: Mapping[str, torch.Tensor] | TensorDictBase) -> list[torch.Tensor]:
        out = []
        for k in self.encoder.in_keys:
            x = obs.get(k) if isinstance(obs, TensorDictBase) else obs[k]
            if x is None:
                raise KeyError(f"observation key {k!r} missing (model in_keys {self.in_keys})")
            out.append(x)
        return out

    def fuse(
        self, view_loc: torch.Tensor, view_scale: torch.Tensor, view_embedding: torch.Tensor
    ) -> Distribution:
        """``q(z^joint | X)`` from the view posteriors (fusion call with embeddings)."""
        return self.fusion(view_loc, view_scale, view_embedding)

    def encode(self, obs: Mapping[str, torch.Tensor] | TensorDictBase, *, sample: bool = True) -> LatentState:
        """Encoder + fusion on one time step (a TensorDict or mapping holding :attr:`in_keys`)."""
        loc, scale, emb = self.encoder(*self._inputs(obs))
        joint = self.fuse(loc, scale, emb)
        if isinstance(joint, UniformMixture):
            # The policy input is the average over the experts at training (of their samples) and at
            # evaluation (of their means): the same kind of input both times. One expert's sample (a draw of
            # the mixture) would differ from the evaluation input by the spread between experts. Eq. 4.15
            # (the ELBO) still uses every expert's own sample, z_views.
            z_views = Normal(loc, scale).rsample() if sample else loc
            z_joint = z_views.mean(0)
            joint_loc, joint_scale = joint.mean, joint.stddev
        else:
            base = joint.base_dist if isinstance(joint, Independent) else joint
            joint_loc, joint_scale = base.loc, base.scale
            z_views = Normal(loc, scale).rsample() if sample else loc
            z_joint = joint.rsample() if sample else joint_loc
        return LatentState(loc, scale, emb, z_views, joint_loc, joint_scale, z_joint)

    # ------------------------------------------------------------------ models
    def predict_views(self, z_views: torch.Tensor, action: torch.Tensor):
        """Unimodal transitions: ``(means, stds [M, *B, D], hidden [M, *B, H])``."""
        return self.transition(z_views, action)

    def joint_prior(
        self,
        state: LatentState,
        action: torch.Tensor,
        views: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    ) -> Distribution:
        """``p(z_{t+1}^joint | Z_t, a_t)``: ``transition_fusion`` of the unimodal predictions
        (``views`` = :meth:`predict_views` output, computed if None), or for the feed-forward
        ablation ``N(GaussianMLP([z_t^joint, a_t]))``."""
        if self.joint_transition is not None:
            mean, std, _ = self.joint_transition(
                torch.cat([state.z_joint, action.to(state.z_joint.dtype)], -1)
            )
            return Independent(Normal(mean, std), 1)
        if views is None:
            views = self.predict_views(state.z_views, action)
        return self.transition_fusion(*views)

    def representation_parameters(self) -> list[nn.Parameter]:
        """Phi of eq. 4.14: every parameter of the model (encoders, fusions, transitions, reward)."""
        return [p for p in self.parameters() if p.requires_grad]

    def policy_module(
        self, out_key: str = "z_joint", *, sample_at_eval: bool = False, sample: bool = True
    ) -> MVDeepMDPPolicyModule:
        """TensorDict module ``obs -> z_joint`` for ``TensorDictSequential(model.policy_module(), actor)``."""
        return MVDeepMDPPolicyModule(self, out_key=out_key, sample_at_eval=sample_at_eval, sample=sample)


class MVDeepMDPRepresentation(TensorDictModuleBase):
    """The representation pass of one time step (encoders + fusion, samples): writes every
    :class:`LatentState` field under ``keys`` (field -> key, default :data:`LATENT_STATE_KEYS`). Wrapped in
    :class:`~peginsert.components.offpolicy_update.TransitionRepresentation` it fills obs and next obs for
    the ELBO and SAC."""

    def __init__(self, model: MVDeepMDP, keys: Mapping[str, object] | None = None) -> None:
        super().__init__()
        self.model = model
        self.keys = {**LATENT_STATE_KEYS, **dict(keys or {})}
        self.in_keys = list(model.in_keys)
        self.out_keys = [self.keys[f.name] for f in fields(LatentState)]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return write_latent_state(tensordict, self.model.encode(tensordict, sample=True), self.keys)


class MVDeepMDPPolicyModule(TensorDictModuleBase):
    """Writes ``z_joint`` from raw observations (Algorithm 7 line 4): a sample under RANDOM
    exploration (and when no exploration type is set), the mean under DETERMINISTIC / MODE / MEAN
    unless ``sample_at_eval``; with ``sample=False`` the mean always. Only ``out_key`` is written."""

    def __init__(self, model: MVDeepMDP, *, out_key: str = "z_joint", sample_at_eval: bool = False,
                 sample: bool = True) -> None:
        super().__init__()
        self.model = model
        self.in_keys = list(model.in_keys)
        self.out_keys = [out_key]
        self.sample_at_eval = bool(sample_at_eval)
        self.sample = bool(sample)

    def _sample(self) -> bool:
        if not self.sample:
            return False
        mode = interaction_type()
        if mode in (InteractionType.DETERMINISTIC, InteractionType.MODE, InteractionType.MEAN):
            return self.sample_at_eval
        return True

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = self.model.encode(tensordict, sample=self._sample())
        tensordict.set(self.out_keys[0], state.z_joint)
        return tensordict


# --------------------------------------------------------------------------------------------------
# factory
# --------------------------------------------------------------------------------------------------


def make_mvdeepmdp(
    observation_spec,
    action_spec,
    *,
    fusion: str | nn.Module = "gpoe",
    image_keys: Sequence[str] = CAMERA_KEYS,
    state_keys: Sequence[str] = ("pose", "twist", "wrench"),
    latent_dim: int = 128,
    embedding_dim: int = 128,
    image_channels: Sequence[int] = THESIS_IMAGE_CHANNELS,
    fusion_kwargs: Mapping[str, object] | None = None,
    encoder_kwargs: Mapping[str, object] | None = None,
    transition_hidden: Sequence[int] = (512, 512),
    reward_hidden: Sequence[int] = (512, 512),
    reward_std: float = REWARD_STD,
    joint_transition: Literal["fusion", "feedforward"] = "fusion",
    joint_transition_hidden: Sequence[int] = (512, 512),
    device: torch.device | str | None = None,
) -> MVDeepMDP:
    """Build :class:`MVDeepMDP` from the env's specs (raw uint8 HWC cameras, float states).

    ``fusion``: a name for :func:`make_fusion` (``fusion_kwargs`` e.g. ``hidden_dim``) or a built
    module. ``encoder_kwargs`` go to :func:`~peginsert.components.encoders.make_multimodal_encoder`
    (strides, ``state_hidden`` (default 2 x 512), ``min_std``...); the camera embeddings are ``embedding_dim``
    wide. ``joint_transition="feedforward"`` is the eq. 4.20 ablation.
    """
    encoder = make_multimodal_encoder(
        observation_spec,
        image_keys=image_keys,
        state_keys=state_keys,
        latent_dim=latent_dim,
        embedding_dim=embedding_dim,
        image_out=embedding_dim,
        image_channels=image_channels,
        **{"state_hidden": (512, 512), **dict(encoder_kwargs or {})},
    )
    if isinstance(fusion, str):
        fusion = make_fusion(
            fusion,
            latent_dim=latent_dim,
            embedding_dim=embedding_dim,
            num_modalities=len(encoder.in_keys),
            **dict(fusion_kwargs or {}),
        )
    model = MVDeepMDP(
        encoder=encoder,
        fusion=fusion,
        action_dim=int(action_spec.shape[-1]),
        transition_hidden=transition_hidden,
        reward_hidden=reward_hidden,
        reward_std=reward_std,
        joint_transition=joint_transition,
        joint_transition_hidden=joint_transition_hidden,
    )
    return model.to(device) if device is not None else model
