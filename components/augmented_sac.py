r"""DrQ and SVEA: SAC with augmented sampled batches, plug-ins of the off-policy core (no auxiliary loss).

DrQ (Kostrikov, Yarats & Fergus 2020, Alg. 1, eq. 3): ``f`` = :class:`~peginsert.components.augmentations.RandomShift`
of both cameras (pad 4 at 64 px, :func:`~peginsert.components.augmentations.shift_pad_for`), drawn
independently for obs and next obs and for each of ``K`` target / ``M`` critic copies::

    y_i = r_i + gamma (1 - d_i) * 1/K sum_k [ min_j Qbar_j(f(s'_i, nu'_ik), a'_ik) - alpha log pi(a'_ik | f(s'_i, nu'_ik)) ]
    L_Q = 1/M sum_m E_i[ sum_j (Q_j(f(s_i, nu_im), a_i) - y_i)^2 ]

The actor and temperature run on copy 1 (the first shifted observation), as DrQ's code does.

SVEA (Hansen, Su & Wang 2021, eq. 7): the batch is shifted first (DrQ's ``f``), then the critic sees the
shifted observation and its random convolution ``g`` (:class:`~peginsert.components.augmentations.RandomConv`),
both against the target of the *shifted clean* next observation only::

    y_i = r_i + gamma (1 - d_i) [ min_j Qbar_j(f(s'_i), a'_i) - alpha log pi(a'_i | f(s'_i)) ]
    L_Q = svea_alpha * E_i[ sum_j (Q_j(f(s_i), a_i) - y_i)^2 ] + svea_beta * E_i[ sum_j (Q_j(g(f(s_i)), a_i) - y_i)^2 ]

The augmentation enters the critic objective only: the actor and temperature run on ``f(s)``.

Both are :class:`~peginsert.components.critic_views.CriticView` lists of the core; the SAC part (losses,
optimizers, schedule) is :func:`~peginsert.components.sac.make_sac_updater`, to which every further keyword
is forwarded. The encoder's camera modalities and the frame size come from the modules' specs.
"""

from __future__ import annotations

import torch

from .augmentations import RandomConv, RandomShift, shift_pad_for
from .critic_views import CriticView
from .encoders import ProjectedEncoder
from .offpolicy_update import OffPolicyUpdater
from .sac import SACModules, make_sac_updater

__all__ = ["camera_keys", "make_drq_updater", "make_shift", "make_svea_updater"]


def camera_keys(modules: SACModules) -> list[str]:
    """The image modalities of the modules' encoder (its in_keys whose encoder is a camera trunk)."""
    if modules.encoder is None:
        raise ValueError("image augmentations need an encoder with camera modalities; these modules have none")
    net = modules.encoder.module
    net = net.encoder if isinstance(net, ProjectedEncoder) else net
    keys = [k for k, enc in net.encoders.items() if enc.image]
    if not keys:
        raise ValueError(f"the encoder reads no camera (modalities {list(net.encoders)}): nothing to augment")
    return keys


def make_shift(modules: SACModules, *, pad: int | None = None, pad_at_64: int = 4,
               generator: torch.Generator | None = None) -> RandomShift:
    """DrQ's shift of every camera of obs and next obs; ``pad`` None: :func:`shift_pad_for` of the frame side
    in the modules' observation spec (``pad_at_64`` pixels at 64 px)."""
    keys = camera_keys(modules)
    if pad is None:
        if modules.observation_spec is None:
            raise ValueError("pad=None sizes the shift from the observation spec, but the modules carry none: "
                             "pass pad explicitly")
        sides = {min(modules.observation_spec[k].shape[-3:-1]) for k in keys}
        if len(sides) != 1:
            raise ValueError(f"cameras {keys} have different frame sizes {sorted(sides)}: pass pad explicitly")
        pad = shift_pad_for(sides.pop(), pad_at_64=pad_at_64)
    return RandomShift(pad, [*keys, *[("next", k) for k in keys]], generator=generator)


def make_drq_updater(
    modules: SACModules,
    *,
    target_augmentations: int = 2,
    critic_augmentations: int = 2,
    pad: int | None = None,
    pad_at_64: int = 4,
    **sac_kwargs,
) -> OffPolicyUpdater:
    """DrQ: ``K = target_augmentations`` and ``M = critic_augmentations`` independent shifts (paper: K = M = 2).

    ``max(K, M)`` copies of the batch, each shifted independently; copy ``v`` enters the target if ``v < K``
    and the critic loss with weight ``1/M`` if ``v < M`` (module docstring). ``**sac_kwargs``: forwarded to
    :func:`~peginsert.components.sac.make_sac_updater` (gamma, tau, lr, ...)."""
    k, m = int(target_augmentations), int(critic_augmentations)
    if k < 1 or m < 1 or k != target_augmentations or m != critic_augmentations:
        raise ValueError(f"target_augmentations and critic_augmentations must be integers >= 1, got "
                         f"{target_augmentations}, {critic_augmentations}")
    shift = make_shift(modules, pad=pad, pad_at_64=pad_at_64)
    views = [CriticView(shift, weight=1.0 / m if v < m else 0.0, target=v < k) for v in range(max(k, m))]
    return make_sac_updater(modules, critic_views=views, **sac_kwargs)


def make_svea_updater(
    modules: SACModules,
    *,
    svea_alpha: float = 0.5,
    svea_beta: float = 0.5,
    pad: int | None = None,
    pad_at_64: int = 4,
    **sac_kwargs,
) -> OffPolicyUpdater:
    """SVEA: shift, then the critic loss ``svea_alpha L_Q(f(s)) + svea_beta L_Q(g(f(s)))`` with the target from
    ``f(s')`` only (paper: alpha = beta = 0.5; named ``svea_*`` apart from SAC's temperature). ``**sac_kwargs``:
    forwarded to :func:`~peginsert.components.sac.make_sac_updater`."""
    alpha, beta = float(svea_alpha), float(svea_beta)
    if not alpha >= 0 or not beta >= 0 or alpha + beta <= 0:
        raise ValueError(f"SVEA needs svea_alpha, svea_beta >= 0 with a positive sum, got {svea_alpha}, {svea_beta}")
    shift = make_shift(modules, pad=pad, pad_at_64=pad_at_64)
    conv = RandomConv(camera_keys(modules))  # the observation only: the next observation feeds the target
    views = [CriticView(None, weight=alpha, target=True), CriticView(conv, weight=beta, target=False)]
    if beta == 0:  # the shifted copy alone (an ablation): skip the encoder pass a zero weight would throw away
        views = views[:1]
    return make_sac_updater(modules, augmentation=shift, critic_views=views, **sac_kwargs)
