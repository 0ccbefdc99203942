"""SAC on multimodal observations (thesis §2.1.6, §3.4, §3.5.1, Table A.1), built on TorchRL.

Model (:func:`make_sac_modules`)::

    raw env tensordict: camera_k uint8 [*B, H, W, 3], pose/twist/wrench float [*B, 6]
      -> encoder  TensorDictModule(MultimodalEncoder), pixel scaling inside (buffers keep uint8) -> "embedding"
      -> actor    ProbabilisticActor: MLP 2x512 ReLU -> (loc, log_std in [-11.5, 1.6]) -> TanhNormal
      -> critics  2 x ValueOperator: MLP 2x512 ReLU on [embedding, action] -> "state_action_value"
    policy (collection) = TensorDictSequential(encoder, actor), runs on raw env tensordicts.

Loss (:func:`make_sac_loss`): TorchRL ``SACLoss`` on ``"embedding"`` (``num_qvalue_nets=2``, ``alpha_init=0.01``,
``target_entropy=-dim(A)/2``, ``delay_qvalue=True``, TD(0) with ``gamma=0.95``); ``SoftUpdate(tau=0.01)``.

Encode once (:class:`~peginsert.components.offpolicy_update.OffPolicyUpdater` with the encoder as its
representation): the encoder runs on obs (with grad) and next obs (no grad), plus once without grad for the
actor on actor updates. Plain TorchRL composition (actor = encoder -> head, critic = encoder -> head,
``make_sac_loss(naive=True)``, benchmark and equivalence test only) re-encodes on every network call inside
``SACLoss``: the actor on obs and next obs, the critic ensemble on obs, the targets on next obs and the
critics again in the actor loss, 8 batch-encodings instead of 2.

SAC-AE gradient stopping (Yarats et al. 2021; thesis §3.4): the critic loss is computed on the tensordict
whose ``embedding`` carries the encoder graph, the actor loss (and from it the alpha loss) on an embedding
without graph, so only the critic trains the encoder (``actor_loss`` alone would let the critic's *input*
gradient reach the encoder: only the critic's parameters are detached there). The update order and its
checks live in the off-policy core.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from peginsert.envs.mdp import CAMERA_KEYS, STATE_KEYS

from .encoders import THESIS_IMAGE_CHANNELS, ProjectedEncoder, make_multimodal_encoder, spec_features
from .offpolicy_update import (
    CriticView,
    NonFiniteLossError,
    OffPolicyUpdater,
    RepresentationObjective,
    TransitionRepresentation,
)

__all__ = ["TanhBoundedNormalParams", "SACModules", "SACOptimizers", "NonFiniteLossError", "make_sac_modules",
           "make_sac_loss", "make_sac_optimizers", "make_sac_updater"]


class TanhBoundedNormalParams(nn.Module):
    r"""Split ``[*B, 2A]`` into ``loc`` and ``scale`` with a bounded log-std (thesis §3.4: ``[-11.5, 1.6]``).

    * ``"softclamp"`` (default, every preset): :math:`\log\sigma = l_{min} + \mathrm{softplus}(l_{max} -
      \mathrm{softplus}(l_{max} - r) - l_{min})`, ~identity inside the range: sigma starts near 1 (original SAC).
    * ``"tanh"`` (SAC-AE / DrQ): :math:`l_{min} + \tfrac12 (l_{max} - l_{min})(\tanh r + 1)`, starts at the
      midpoint (sigma ~ 0.007 for the thesis bounds: in practice the policy does not explore).
    * ``"clamp"``: ``clamp(r, l_min, l_max)`` (zero gradient outside the range).

    Hand-written: tensordict's ``NormalParamExtractor`` maps the scale by name and has no bounded log-std.
    """

    MAPPINGS = ("tanh", "softclamp", "clamp")

    def __init__(self, *, log_std_bounds: Sequence[float] = (-11.5, 1.6), mapping: str = "softclamp") -> None:
        super().__init__()
        lo, hi = (float(b) for b in log_std_bounds)
        if not lo < hi:
            raise ValueError(f"log_std_bounds must be (low, high) with low < high, got {tuple(log_std_bounds)}")
        if mapping not in self.MAPPINGS:
            raise ValueError(f"mapping must be one of {self.MAPPINGS}, got {mapping!r}")
        self.log_std_bounds, self.mapping = (lo, hi), mapping

    def log_std(self, raw: torch.Tensor) -> torch.Tensor:
        lo, hi = self.log_std_bounds
        if self.mapping == "tanh":
            return lo + 0.5 * (hi - lo) * (torch.tanh(raw) + 1.0)
        if self.mapping == "softclamp":
            return lo + F.softplus(hi - F.softplus(hi - raw) - lo)
        return raw.clamp(lo, hi)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, raw = x.chunk(2, dim=-1)
        return loc, self.log_std(raw).exp()

    def extra_repr(self) -> str:
        return f"log_std_bounds={self.log_std_bounds}, mapping={self.mapping!r}"


def _mlp(in_features: int, out_features: int, hidden: Sequence[int]) -> MLP:
    return MLP(in_features=int(in_features), out_features=int(out_features), num_cells=[int(h) for h in hidden],
               activation_class=nn.ReLU)


class _ActorHead(nn.Module):
    """``MLP(*features) -> (loc, scale)``; the MLP concatenates several inputs (state-only SAC)."""

    def __init__(self, mlp: nn.Module, params: TanhBoundedNormalParams) -> None:
        super().__init__()
        self.mlp, self.params = mlp, params

    def forward(self, *features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.params(self.mlp(*features))


@dataclass
class SACModules:
    """What :func:`make_sac_modules` builds.

    Attributes:
        encoder: TensorDictModule of a :class:`~peginsert.components.encoders.MultimodalEncoder` writing
            ``embedding_key`` from raw observations, or None (state-only SAC: the heads read ``feature_keys``).
        actor: ProbabilisticActor (TanhNormal) reading ``feature_keys``, writing ``action`` and its log-prob.
        qvalue_nets: independently initialised ValueOperators on ``[*feature_keys, "action"]`` ->
            ``state_action_value``; SACLoss stacks their parameters (then the loss' copies are the live ones).
        policy: collection policy ``encoder -> actor`` (``actor`` alone without an encoder), on raw env
            tensordicts; it writes only ``action`` (+ ``loc``/``scale``/log-prob).
        feature_keys: what the heads read: ``[embedding_key]`` or the state keys.
        observation_spec: the spec the modules were built from (augmentations size themselves from it).
    """

    encoder: TensorDictModule | None
    actor: ProbabilisticActor
    qvalue_nets: list[ValueOperator]
    policy: TensorDictModule
    feature_keys: list[str]
    action_spec: object
    embedding_key: str = "embedding"
    observation_spec: object = None


def make_sac_modules(
    observation_spec,
    action_spec,
    *,
    image_keys: Sequence[str] = CAMERA_KEYS,
    state_keys: Sequence[str] = STATE_KEYS,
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
    latent_dim: int | None = None,
    device: torch.device | str | None = None,
) -> SACModules:
    """Encoder, actor, critics and collection policy; all sizes from the env's specs (raw: uint8 HWC cameras).

    ``image_keys`` / ``state_keys``, ``image_channels``, ``image_out`` / ``state_out`` (128 / 64) and
    ``encoder_kwargs`` (strides, ...) go to :func:`~peginsert.components.encoders.make_multimodal_encoder`;
    ``image_keys=()`` is state SAC through projection layers. ``use_encoder=False``: no encoder, the heads read
    the concatenated ``state_keys`` (needs ``image_keys=()``). ``hidden``: actor and critic MLPs (2 x 512 ReLU);
    ``log_std_bounds`` / ``log_std_mapping``: see :class:`TanhBoundedNormalParams`; TanhNormal bounds from
    ``action_spec``. ``num_qvalue_nets=2``: clipped double Q.
    """
    image_keys, state_keys = list(image_keys), list(state_keys)
    action_dim = int(action_spec.shape[-1])
    encoder = None
    if use_encoder:
        net = make_multimodal_encoder(observation_spec, image_keys=image_keys, state_keys=state_keys,
                                      image_channels=image_channels, image_out=image_out, state_out=state_out,
                                      **dict(encoder_kwargs or {}))
        if latent_dim is not None:
            net = ProjectedEncoder(net, latent_dim)
        encoder = TensorDictModule(net, in_keys=net.in_keys, out_keys=[embedding_key])
        feature_keys, in_features = [embedding_key], net.out_features
    elif latent_dim is not None:
        raise ValueError(f"latent_dim={latent_dim} projects the encoder's embeddings: it needs use_encoder=True")
    elif image_keys or not state_keys:
        raise ValueError("use_encoder=False is for state-only SAC: pass image_keys=() and at least one state key")
    else:
        feature_keys = state_keys
        in_features = sum(spec_features(observation_spec, k) for k in state_keys)

    params = TanhBoundedNormalParams(log_std_bounds=log_std_bounds, mapping=log_std_mapping)
    actor = ProbabilisticActor(
        TensorDictModule(_ActorHead(_mlp(in_features, 2 * action_dim, hidden), params), in_keys=list(feature_keys),
                         out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high, "tanh_loc": False},
        return_log_prob=True,
    )
    qvalue_nets = [ValueOperator(_mlp(in_features + action_dim, 1, hidden), in_keys=[*feature_keys, "action"],
                                 out_keys=["state_action_value"]) for _ in range(int(num_qvalue_nets))]
    policy = actor if encoder is None else TensorDictSequential(
        encoder, actor, selected_out_keys=["loc", "scale", "action", *actor.log_prob_keys])
    if device is not None:
        for m in (encoder, actor, *qvalue_nets):
            if m is not None:
                m.to(device)
    return SACModules(encoder=encoder, actor=actor, qvalue_nets=qvalue_nets, policy=policy,
                      feature_keys=list(feature_keys), action_spec=action_spec, embedding_key=embedding_key,
                      observation_spec=observation_spec)


def make_sac_loss(
    modules: SACModules,
    *,
    naive: bool = False,
    alpha_init: float = 0.01,
    target_entropy: float | None = None,
    gamma: float = 0.95,
    loss_function: str = "l2",
    fixed_alpha: bool = False,
) -> SACLoss:
    """``SACLoss`` with a TD(0) estimator; ``target_entropy`` None = ``-dim(A)/2`` (§3.5.1).

    Encode once (default): actor and critics read ``modules.feature_keys``. ``naive=True`` (benchmark /
    equivalence test only): actor = ``encoder -> actor``, critic_i = ``encoder -> critic_i`` from the *same*
    module objects, so SACLoss re-encodes on every call (its target critics hold a delayed copy of the
    encoder); SACLoss stacks the critic heads at construction, so for an equal-parameter comparison build
    both losses from the same fresh ``modules``. ``loss_function="l2"`` is eq. 2.17's squared soft Bellman
    residual. The critics are passed as a list, so SACLoss keeps their independent initialisations.
    """
    actor, qvalues = modules.actor, list(modules.qvalue_nets)
    if naive:
        if modules.encoder is None:
            raise ValueError("the naive composition needs an encoder (use_encoder=True)")
        # encoder + the actor's own two modules (head, SafeProbabilisticModule): same distribution.
        actor = ProbabilisticTensorDictSequential(modules.encoder, *modules.actor.module)
        qvalues = [TensorDictSequential(modules.encoder, q) for q in qvalues]
    action_dim = int(modules.action_spec.shape[-1])
    loss = SACLoss(
        actor_network=actor,
        qvalue_network=qvalues,
        num_qvalue_nets=len(qvalues),
        loss_function=loss_function,
        alpha_init=float(alpha_init),
        target_entropy=float(-action_dim / 2.0 if target_entropy is None else target_entropy),
        delay_qvalue=True,
        delay_actor=False,
        fixed_alpha=fixed_alpha,
        action_spec=modules.action_spec,
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=float(gamma))
    return loss


def _unique_params(*groups: Iterable[torch.Tensor], exclude: Iterable[torch.Tensor] = ()) -> list[nn.Parameter]:
    """Leaf trainable ``nn.Parameter`` s of ``groups`` in order, once each, without ``exclude``; SACLoss'
    expanded (non-leaf) views of parameters shared by several critics are skipped (their leaf comes with its
    owner)."""
    seen = {id(p) for p in exclude}
    out: list[nn.Parameter] = []
    for p in (p for group in groups for p in group):
        if isinstance(p, nn.Parameter) and p.is_leaf and p.requires_grad and id(p) not in seen:
            seen.add(id(p))
            out.append(p)
    return out


@dataclass
class SACOptimizers:
    """Optimisers and the parameter groups they own."""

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
    """Adam for critic (+ ``encoder``: SAC-AE, the critic loss trains it), actor (minus any encoder parameter,
    which the naive composition's actor contains) and log-alpha (thesis Table A.1)."""
    enc = list(encoder.parameters()) if encoder is not None else []
    critic_params = _unique_params(loss.qvalue_network_params.values(True, True), enc)
    actor_params = _unique_params(loss.actor_network_params.values(True, True), exclude=enc)
    if not critic_params or not actor_params:
        raise ValueError("found no trainable critic or actor parameters in the loss")
    # fused=True: torch's one-kernel Adam over every tensor, not a Python loop of per-tensor ops; with it state SAC
    # went from 0.975 to 1.005 of 789cc3c's update rate (results/benchmarks/bench_learner_vs_789cc3c_state_cpuclock
    # *_before_fused.json and .json, +-5 % per round); it differs from the loop by float rounding only
    critic = torch.optim.Adam(critic_params, lr=lr, betas=tuple(betas), fused=True)
    actor = torch.optim.Adam(actor_params, lr=lr if actor_lr is None else actor_lr, betas=tuple(betas), fused=True)
    alpha = None
    if isinstance(loss.log_alpha, nn.Parameter):
        alpha = torch.optim.Adam([loss.log_alpha], lr=alpha_lr, betas=tuple(alpha_betas), fused=True)
    return SACOptimizers(critic, actor, alpha, critic_params, actor_params)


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
    objectives: Sequence[RepresentationObjective] = (),
    augmentation=None,
    critic_views: Sequence[CriticView] | None = None,
) -> OffPolicyUpdater:
    """Loss + ``SoftUpdate(tau)`` + Adam optimisers in an :class:`OffPolicyUpdater` with the encoder as its
    representation (SAC is the core with no objective plugged in; the critic optimizer steps the encoder).
    ``naive=True``: the re-encoding composition, same schedule, benchmarks only (its encoder also receives
    actor-loss gradients).

    Plug-ins (DrQ, SVEA, PAD, DeepMDP, DBC build on this): ``augmentation`` / ``critic_views`` go to the core
    unchanged; ``objectives`` are auxiliary losses on the encoder's features. An objective whose optimizer
    holds the encoder's parameters owns them (the critic optimizer then steps the critic heads only and the
    critic's encoder gradient is stepped with the objective's, Alg. 7 line 13)."""
    loss = make_sac_loss(modules, naive=naive, alpha_init=alpha_init, target_entropy=target_entropy, gamma=gamma,
                         loss_function=loss_function, fixed_alpha=fixed_alpha)
    target_updater = SoftUpdate(loss, tau=float(tau))
    owned = {id(p) for o in objectives for g in o.optimizer.param_groups for p in g["params"]}
    encoder = modules.encoder
    if encoder is not None and any(id(p) in owned for p in encoder.parameters()):
        encoder = None  # an objective's optimizer steps it
    opts = make_sac_optimizers(loss, encoder=encoder, lr=lr, alpha_lr=alpha_lr, alpha_betas=alpha_betas)
    representation = None if naive or modules.encoder is None else TransitionRepresentation(modules.encoder)
    return OffPolicyUpdater(loss, critic_optimizer=opts.critic, actor_optimizer=opts.actor, alpha_optimizer=opts.alpha,
                            target_updater=target_updater, representation=representation, objectives=objectives,
                            augmentation=augmentation, critic_views=critic_views,
                            actor_update_every=actor_update_every, max_grad_norm=max_grad_norm)
