"""SAC on multimodal observations (thesis §2.1.6, §3.4, §3.5.1, Table A.1), built on TorchRL.

Model (:func:`make_sac_modules`)::

    raw env tensordict: camera_k uint8 [*B, H, W, 3], pose/twist/wrench float [*B, 6]
      -> encoder  (TensorDictModule, PixelScale inside, so buffers keep uint8)   -> "embedding"
      -> actor    ProbabilisticActor: MLP 2x512 ReLU -> (loc, log_std in [-11.5, 1.6]) -> TanhNormal
      -> critics  2 x ValueOperator: MLP 2x512 ReLU on [embedding, action] -> "state_action_value"
    policy (collection) = TensorDictSequential(encoder, actor), runs on raw env tensordicts.

Loss (:func:`make_sac_loss`): TorchRL ``SACLoss`` whose actor and critics read ``"embedding"``
directly (its in_keys are ``embedding``, ``("next", "embedding")``, ``action``, reward/done), with
``num_qvalue_nets=2``, ``alpha_init=0.01``, ``target_entropy=-dim(A)/2``, ``delay_qvalue=True``,
``fixed_alpha=False``, a TD(0) value estimator with ``gamma=0.95``; ``SoftUpdate(tau=0.01)``.

Encode once (:class:`~peginsert.components.offpolicy_update.OffPolicyUpdater` with the encoder as its
representation): the shared encoder runs on the observation (with grad) and on the next observation (under
``no_grad``), plus once more without grad for the actor on actor updates; the loss terms are then
computed from the embeddings. Plain TorchRL composition (actor = encoder -> head, critic =
encoder -> head) re-encodes the images on every network call inside ``SACLoss``: the actor on obs
and on next obs, the critic ensemble (vmapped over 2 nets) on obs, the target ensemble on next obs
and the critic ensemble again in the actor loss, i.e. 8 batch-encodings instead of 2.
:func:`make_naive_sac_loss` builds that composition from the same modules (benchmark and
equivalence test only).

SAC-AE gradient stopping (Yarats et al. 2021; thesis §3.4): the critic loss is computed on the
tensordict whose ``embedding`` carries the encoder graph, the actor loss (and from it the alpha
loss) on an embedding without graph, so the encoder is trained by the critic only (``actor_loss`` alone
would let the critic's *input* gradient reach the encoder, since only the critic's parameters are
detached there). The update order and its checks live in the off-policy core.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from .encoders import THESIS_IMAGE_CHANNELS, feature_dim_from_spec, make_multimodal_encoder
from .offpolicy_update import NonFiniteLossError, OffPolicyUpdater, TransitionRepresentation
from .transforms import PixelScale

__all__ = [
    "PixelScaledEncoder",
    "TanhBoundedNormalParams",
    "SACModules",
    "SACOptimizers",
    "NonFiniteLossError",
    "make_sac_modules",
    "make_sac_loss",
    "make_naive_sac_loss",
    "make_sac_optimizers",
    "make_sac_updater",
]

# --------------------------------------------------------------------------------------------------
# networks
# --------------------------------------------------------------------------------------------------


class PixelScaledEncoder(nn.Module):
    """A :class:`~peginsert.components.encoders.MultimodalEncoder` that takes raw uint8 HWC frames.

    ``forward(*inputs)`` takes the tensors in ``encoder.in_keys`` order; image inputs (``image_keys``)
    go through :class:`~peginsert.components.transforms.PixelScale` (uint8 HWC -> float CHW in
    ``[-0.5, 0.5]``) first, so replay buffers store uint8 frames and the scaling runs per batch.
    """

    def __init__(self, *, encoder: nn.Module, image_keys: Sequence[str]) -> None:
        super().__init__()
        self.encoder = encoder
        self.image_keys = tuple(image_keys)
        unknown = [k for k in self.image_keys if k not in encoder.in_keys]
        if unknown:
            raise ValueError(f"image_keys {unknown} are not inputs of the encoder {encoder.in_keys}")
        self.pixel_scale = PixelScale(in_keys=list(self.image_keys)) if self.image_keys else None
        self.out_features = int(encoder.out_features)

    @property
    def in_keys(self) -> list[str]:
        return list(self.encoder.in_keys)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        keys = self.encoder.in_keys
        if len(inputs) != len(keys):
            raise ValueError(f"expected {len(keys)} inputs in order {keys}, got {len(inputs)}")
        if self.pixel_scale is None:
            return self.encoder(*inputs)
        by_key = dict(zip(keys, inputs))
        scaled = self.pixel_scale(**{k: by_key[k] for k in self.image_keys})
        if not isinstance(scaled, tuple):
            scaled = (scaled,)
        by_key.update(zip(self.image_keys, scaled))
        return self.encoder(*(by_key[k] for k in keys))


class TanhBoundedNormalParams(nn.Module):
    r"""Split ``[*B, 2A]`` into ``loc`` and ``scale`` with a bounded log-std.

    ``mapping="tanh"`` (SAC-AE / DrQ form, the lineage the thesis cites for its gradient stopping):

    .. math:: \log\sigma = l_{min} + \tfrac12 (l_{max} - l_{min}) (\tanh r + 1) \in (l_{min}, l_{max})

    so a fresh network starts at the midpoint (``-4.95`` for thesis bounds, sigma ~ 0.007, which
    the entropy tuning then raises: in practice too slowly, the policy does not explore).
    ``mapping="softclamp"`` (default, as every preset):
    :math:`\log\sigma = l_{min} + \mathrm{softplus}(l_{max} - \mathrm{softplus}(l_{max} - r) - l_{min})`,
    a smooth clamp (~identity inside the range, so sigma starts near 1 as in the original SAC).
    ``mapping="clamp"``: hard ``clamp(r, l_min, l_max)`` (zero gradient outside the range).

    Thesis §3.4: ``log sigma`` in ``[-11.5, 1.6]``.
    """

    MAPPINGS = ("tanh", "softclamp", "clamp")

    def __init__(self, *, log_std_bounds: Sequence[float] = (-11.5, 1.6), mapping: str = "softclamp") -> None:
        super().__init__()
        lo, hi = (float(b) for b in log_std_bounds)
        if not lo < hi:
            raise ValueError(
                f"log_std_bounds must be (low, high) with low < high, got {tuple(log_std_bounds)}"
            )
        if mapping not in self.MAPPINGS:
            raise ValueError(f"mapping must be one of {self.MAPPINGS}, got {mapping!r}")
        self.log_std_bounds = (lo, hi)
        self.mapping = mapping

    def log_std(self, raw: torch.Tensor) -> torch.Tensor:
        lo, hi = self.log_std_bounds
        if self.mapping == "tanh":
            return lo + 0.5 * (hi - lo) * (torch.tanh(raw) + 1.0)
        if self.mapping == "softclamp":
            upper = hi - F.softplus(hi - raw)
            return lo + F.softplus(upper - lo)
        return raw.clamp(lo, hi)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, raw = x.chunk(2, dim=-1)
        return loc, self.log_std(raw).exp()

    def extra_repr(self) -> str:
        return f"log_std_bounds={self.log_std_bounds}, mapping={self.mapping!r}"


def _mlp(in_features: int, out_features: int, hidden: Sequence[int]) -> MLP:
    return MLP(
        in_features=int(in_features),
        out_features=int(out_features),
        num_cells=[int(h) for h in hidden],
        activation_class=nn.ReLU,
    )


class _ActorHead(nn.Module):
    """``MLP(*features) -> (loc, scale)``; the MLP concatenates several inputs (state-only SAC)."""

    def __init__(self, mlp: nn.Module, params: TanhBoundedNormalParams) -> None:
        super().__init__()
        self.mlp = mlp
        self.params = params

    def forward(self, *features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.params(self.mlp(*features))


@dataclass
class SACModules:
    """What :func:`make_sac_modules` builds.

    Attributes:
        encoder: TensorDictModule writing ``embedding_key`` from raw observations, or None
            (state-only SAC: the heads read the concatenated ``feature_keys`` directly).
        encoder_net: the :class:`PixelScaledEncoder` inside ``encoder`` (hook target), or None.
        actor: ProbabilisticActor (TanhNormal) reading ``feature_keys``, writing ``action`` and
            ``action_log_prob``.
        qvalue_nets: ``num_qvalue_nets`` independently initialised ValueOperators reading
            ``[*feature_keys, "action"]`` and writing ``state_action_value``. SACLoss stacks
            their parameters; after that the loss' ``qvalue_network_params`` are the live ones.
        policy: collection policy ``encoder -> actor`` (just ``actor`` without an encoder), run it
            on raw env tensordicts; it writes only ``action`` (+ ``loc``/``scale``/log-prob).
        feature_keys: what the heads read: ``[embedding_key]`` or the state keys.
        action_spec: the env's action spec.
    """

    encoder: TensorDictModule | None
    encoder_net: PixelScaledEncoder | None
    actor: ProbabilisticActor
    qvalue_nets: list[ValueOperator]
    policy: TensorDictModule
    feature_keys: list[str]
    action_spec: object
    embedding_key: str = "embedding"
    extra: dict = field(default_factory=dict)


def make_sac_modules(
    observation_spec,
    action_spec,
    *,
    image_keys: Sequence[str] = ("camera_0", "camera_1"),
    state_keys: Sequence[str] = ("pose", "twist", "wrench"),
    image_channels: Sequence[int] = THESIS_IMAGE_CHANNELS,
    image_out: int = 128,
    state_out: int = 64,
    hidden: Sequence[int] = (512, 512),
    log_std_bounds: Sequence[float] = (-11.5, 1.6),
    log_std_mapping: str = "softclamp",
    num_qvalue_nets: int = 2,
    use_encoder: bool = True,
    embedding_key: str = "embedding",
    encoder_kwargs: Mapping[str, object] | None = None,
    device: torch.device | str | None = None,
) -> SACModules:
    """Build encoder, actor, critics and collection policy; all sizes come from the specs.

    Args:
        observation_spec: the env's ``Composite`` observation spec (raw: uint8 HWC cameras).
        action_spec: the env's bounded action spec (TanhNormal bounds are taken from it).
        image_keys, state_keys: modalities of the shared :class:`MultimodalEncoder` (image keys
            first). ``image_keys=()`` gives a state-only model with projection layers.
        image_channels: conv filters (thesis ``(32, 64, 128, 256)``, CPU preset ``(16, 32, 32, 32)``).
        image_out, state_out: embedding sizes per image / state modality (128 / 64).
        hidden: actor and critic MLP hidden sizes (2 x 512, ReLU).
        log_std_bounds: actor log-std range (``[-11.5, 1.6]``).
        log_std_mapping: how the raw output is bounded, see :class:`TanhBoundedNormalParams`.
        num_qvalue_nets: number of critics (2: clipped double Q).
        use_encoder: False = plain state SAC without an encoder; the heads read the
            concatenation of ``state_keys`` (requires ``image_keys=()``).
        embedding_key: key the encoder writes and the heads read.
        encoder_kwargs: extra keyword arguments for ``make_multimodal_encoder`` (strides, ...).
        device: where to put the modules.
    """
    image_keys, state_keys = list(image_keys), list(state_keys)
    batch_ndim = len(observation_spec.shape)
    action_dim = int(action_spec.shape[-1])
    if use_encoder:
        enc = make_multimodal_encoder(
            observation_spec,
            image_keys=image_keys,
            state_keys=state_keys,
            image_channels=image_channels,
            image_out=image_out,
            state_out=state_out,
            **dict(encoder_kwargs or {}),
        )
        encoder_net = PixelScaledEncoder(encoder=enc, image_keys=image_keys)
        encoder = TensorDictModule(encoder_net, in_keys=encoder_net.in_keys, out_keys=[embedding_key])
        feature_keys = [embedding_key]
        in_features = encoder_net.out_features
    else:
        if image_keys:
            raise ValueError("use_encoder=False is for state-only SAC: pass image_keys=()")
        if not state_keys:
            raise ValueError("state-only SAC needs at least one state key")
        encoder_net, encoder = None, None
        feature_keys = state_keys
        in_features = sum(
            feature_dim_from_spec(observation_spec[k], batch_ndim=batch_ndim) for k in state_keys
        )

    actor_net = _ActorHead(
        _mlp(in_features, 2 * action_dim, hidden),
        TanhBoundedNormalParams(log_std_bounds=log_std_bounds, mapping=log_std_mapping),
    )
    low = action_spec.space.low
    high = action_spec.space.high
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=list(feature_keys), out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high, "tanh_loc": False},
        return_log_prob=True,
    )
    qvalue_nets = [
        ValueOperator(
            _mlp(in_features + action_dim, 1, hidden),
            in_keys=[*feature_keys, "action"],
            out_keys=["state_action_value"],
        )
        for _ in range(int(num_qvalue_nets))
    ]
    if encoder is not None:
        policy = TensorDictSequential(
            encoder,
            actor,
            selected_out_keys=["loc", "scale", "action", *actor.log_prob_keys],
        )
    else:
        policy = actor
    modules = SACModules(
        encoder=encoder,
        encoder_net=encoder_net,
        actor=actor,
        qvalue_nets=qvalue_nets,
        policy=policy,
        feature_keys=list(feature_keys),
        action_spec=action_spec,
        embedding_key=embedding_key,
    )
    if device is not None:
        for m in (encoder, actor, *qvalue_nets):
            if m is not None:
                m.to(device)
    return modules


# --------------------------------------------------------------------------------------------------
# losses
# --------------------------------------------------------------------------------------------------


def _sac_loss(
    actor,
    qvalue,
    action_spec,
    *,
    num_qvalue_nets: int,
    alpha_init: float,
    target_entropy: float | None,
    gamma: float,
    loss_function: str,
    fixed_alpha: bool,
) -> SACLoss:
    action_dim = int(action_spec.shape[-1])
    if target_entropy is None:
        target_entropy = -action_dim / 2.0  # thesis §3.5.1: -dim(A)/2
    loss = SACLoss(
        actor_network=actor,
        qvalue_network=qvalue,
        num_qvalue_nets=int(num_qvalue_nets),
        loss_function=loss_function,
        alpha_init=float(alpha_init),
        target_entropy=float(target_entropy),
        delay_qvalue=True,
        delay_actor=False,
        fixed_alpha=fixed_alpha,
        action_spec=action_spec,
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=float(gamma))
    return loss


def make_sac_loss(
    modules: SACModules,
    *,
    alpha_init: float = 0.01,
    target_entropy: float | None = None,
    gamma: float = 0.95,
    loss_function: str = "l2",
    fixed_alpha: bool = False,
) -> SACLoss:
    """Encode-once ``SACLoss``: actor and critics read ``modules.feature_keys`` (the embedding).

    ``target_entropy`` None = ``-dim(A)/2``. ``loss_function="l2"`` is the squared soft Bellman
    residual of thesis eq. 2.17 (TorchRL's default would be smooth-L1). The critics are passed as a
    list, so SACLoss stacks their independent initialisations (a single module would be expanded
    and re-drawn uniformly between its min and max weight).
    """
    return _sac_loss(
        modules.actor,
        list(modules.qvalue_nets),
        modules.action_spec,
        num_qvalue_nets=len(modules.qvalue_nets),
        alpha_init=alpha_init,
        target_entropy=target_entropy,
        gamma=gamma,
        loss_function=loss_function,
        fixed_alpha=fixed_alpha,
    )


def make_naive_sac_loss(
    modules: SACModules,
    *,
    alpha_init: float = 0.01,
    target_entropy: float | None = None,
    gamma: float = 0.95,
    loss_function: str = "l2",
    fixed_alpha: bool = False,
) -> SACLoss:
    """The plain TorchRL composition (benchmark / equivalence test only, not for training).

    actor = ``encoder -> actor`` and critic_i = ``encoder -> critic_i``, built from the *same*
    module objects as ``modules``, so SACLoss re-encodes the images on every network call. The
    encoder parameters are shared (not copied) by the actor and both critics; SACLoss' target
    critics hold a (delayed) copy of the encoder. For an equal-parameter comparison with
    :func:`make_sac_loss`, build both from the same fresh ``modules`` before any update: SACLoss
    stacks the critic heads into its own parameters at construction, so later updates of one loss
    are not seen by the other (the encoder and actor parameters are shared).
    """
    if modules.encoder is None:
        raise ValueError("the naive composition needs an encoder (use_encoder=True)")
    # encoder + the actor's own two modules (head, SafeProbabilisticModule): same distribution.
    actor = ProbabilisticTensorDictSequential(modules.encoder, *modules.actor.module)
    qvalues = [TensorDictSequential(modules.encoder, q) for q in modules.qvalue_nets]
    return _sac_loss(
        actor,
        qvalues,
        modules.action_spec,
        num_qvalue_nets=len(qvalues),
        alpha_init=alpha_init,
        target_entropy=target_entropy,
        gamma=gamma,
        loss_function=loss_function,
        fixed_alpha=fixed_alpha,
    )


# --------------------------------------------------------------------------------------------------
# optimisation
# --------------------------------------------------------------------------------------------------


def _unique_params(
    *groups: Iterable[torch.Tensor], exclude: Iterable[torch.Tensor] = ()
) -> list[nn.Parameter]:
    """Leaf ``nn.Parameter`` s of ``groups`` in order, without duplicates and without ``exclude``.

    Non-leaf entries (SACLoss' expanded views of parameters shared by several critics) are skipped:
    their leaf appears through the module that owns it.
    """
    seen = {id(p) for p in exclude}
    out: list[nn.Parameter] = []
    for group in groups:
        for p in group:
            if isinstance(p, nn.Parameter) and p.is_leaf and p.requires_grad and id(p) not in seen:
                seen.add(id(p))
                out.append(p)
    return out


@dataclass
class SACOptimizers:
    """Optimisers and the parameter groups they own (the updater clips each group separately)."""

    critic: torch.optim.Optimizer
    actor: torch.optim.Optimizer
    alpha: torch.optim.Optimizer | None
    critic_params: list[nn.Parameter]
    actor_params: list[nn.Parameter]


def make_sac_optimizers(
    loss: SACLoss,
    *,
    encoder: nn.Module | None = None,
    lr: float = 3e-4,
    actor_lr: float | None = None,
    alpha_lr: float = 3e-4,
    betas: Sequence[float] = (0.9, 0.999),
    alpha_betas: Sequence[float] = (0.5, 0.999),
) -> SACOptimizers:
    """Adam for critic (+ encoder), actor and log-alpha (thesis Table A.1).

    ``critic`` owns the critics' parameters plus ``encoder`` 's (SAC-AE: the encoder is trained by
    the critic loss); ``actor`` owns the actor's parameters minus any encoder parameter (relevant
    for the naive composition, whose actor contains the encoder).
    """
    enc = list(encoder.parameters()) if encoder is not None else []
    critic_params = _unique_params(loss.qvalue_network_params.values(True, True), enc)
    actor_params = _unique_params(loss.actor_network_params.values(True, True), exclude=enc)
    if not critic_params or not actor_params:
        raise ValueError("found no trainable critic or actor parameters in the loss")
    critic = torch.optim.Adam(critic_params, lr=lr, betas=tuple(betas))
    actor = torch.optim.Adam(actor_params, lr=lr if actor_lr is None else actor_lr, betas=tuple(betas))
    alpha = None
    if isinstance(loss.log_alpha, nn.Parameter):
        alpha = torch.optim.Adam([loss.log_alpha], lr=alpha_lr, betas=tuple(alpha_betas))
    return SACOptimizers(
        critic=critic, actor=actor, alpha=alpha, critic_params=critic_params, actor_params=actor_params
    )


def make_sac_updater(
    modules: SACModules,
    *,
    naive: bool = False,
    gamma: float = 0.95,
    tau: float = 0.01,
    alpha_init: float = 0.01,
    target_entropy: float | None = None,
    loss_function: str = "l2",
    fixed_alpha: bool = False,
    lr: float = 3e-4,
    alpha_lr: float = 3e-4,
    alpha_betas: Sequence[float] = (0.5, 0.999),
    actor_update_every: int = 2,
    max_grad_norm: float | None = None,
) -> OffPolicyUpdater:
    """Loss + TD(0) estimator + ``SoftUpdate(tau)`` + Adam optimisers + the :class:`OffPolicyUpdater` (no
    objectives: SAC is the core with nothing plugged in; the critic optimizer also steps the encoder).

    ``naive=True`` builds the re-encoding composition (:func:`make_naive_sac_loss`) with the same
    schedule, for benchmarks only: its encoder also receives actor-loss gradients.
    """
    kw = dict(
        alpha_init=alpha_init,
        target_entropy=target_entropy,
        gamma=gamma,
        loss_function=loss_function,
        fixed_alpha=fixed_alpha,
    )
    loss = make_naive_sac_loss(modules, **kw) if naive else make_sac_loss(modules, **kw)
    target_updater = SoftUpdate(loss, tau=float(tau))
    encoder_net = modules.encoder
    opts = make_sac_optimizers(loss, encoder=encoder_net, lr=lr, alpha_lr=alpha_lr, alpha_betas=alpha_betas)
    representation = None if naive or modules.encoder is None else TransitionRepresentation(modules.encoder)
    return OffPolicyUpdater(
        loss,
        critic_optimizer=opts.critic,
        actor_optimizer=opts.actor,
        alpha_optimizer=opts.alpha,
        target_updater=target_updater,
        representation=representation,
        actor_update_every=actor_update_every,
        max_grad_norm=max_grad_norm,
    )
