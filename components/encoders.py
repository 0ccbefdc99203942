"""Observation encoders (thesis §3.4 SAC, §4.1.3 MVDeepMDP): one encoder per modality, one factory.

Per modality (:class:`ModalityEncoder`), trunk -> embedding ``e``::

    camera  uint8 [*B, H, W, C] (pixel-scaled inside, so buffers keep uint8) or float [*B, C, H, W] in [-0.5, 0.5]
            -> ConvNet: L x (Conv2d -> channel LayerNorm -> SiLU), 32-64-128-256 -> SpatialSoftmax [*B, 2 C_L]
            -> projection Linear -> LayerNorm -> tanh                                    [*B, image_out]
    state   float [*B, F] -> projection (SAC, [*B, state_out]) or L x (Linear -> LayerNorm -> SiLU) (MVDeepMDP)

With ``latent_dim`` (MVDeepMDP) every modality adds a Gaussian head ``Linear -> NormalParamExtractor`` on ``e``
and :class:`MultimodalEncoder` returns ``(means, stds [M, *B, D], embeddings [M, *B, E])`` (embeddings
projected to a common ``E`` where they differ), the input of ``fusion(means, stds, embeddings)``; without
it, the concatenation ``[e_1 | ... | e_M]`` (SAC). All sizes come from the env's observation spec.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
from tensordict.nn import NormalParamExtractor
from torch import nn
from torchrl.modules import MLP, ConvNet

from peginsert.envs.mdp import CAMERA_KEYS, STATE_KEYS

from .fusion import ln_silu_mlp
from .transforms import PixelScale

__all__ = ["SpatialSoftmax", "ChannelLayerNorm", "ModalityEncoder", "MultimodalEncoder", "ProjectedEncoder", "projection",
           "gaussian_head", "spec_features", "make_multimodal_encoder", "THESIS_IMAGE_CHANNELS", "CPU_IMAGE_CHANNELS"]

#: Filter sizes of the thesis CNN (§3.4).
THESIS_IMAGE_CHANNELS: tuple[int, ...] = (32, 64, 128, 256)
#: A cheaper preset for CPU-only training. Forward+backward of one camera trunk on 128 images 64x64,
#: 2 CPU cores, torch 2.14.1: ~31 ms (32k params) vs ~143 ms for the thesis channels (455k params).
CPU_IMAGE_CHANNELS: tuple[int, ...] = (16, 32, 32, 32)


class SpatialSoftmax(nn.Module):
    r"""Spatial soft-argmax (Levine et al. 2016); hand-written: neither torchrl nor tensordict ships one.

    Per channel ``c`` of ``a [*B, C, H, W]``: :math:`s_{cij} = \mathrm{softmax}_{ij}(a_{cij} / T)`,
    :math:`f_c = (\sum_{ij} s_{cij} x_j, \sum_{ij} s_{cij} y_i)` with ``x_j = -1 + 2j/(W-1)``,
    ``y_i = -1 + 2i/(H-1)`` (a size-1 axis maps to 0) -> ``[*B, 2C]`` ordered ``(x_0, y_0, x_1, ...)``, at any
    resolution. ``log T`` is a learned scalar (``learnable_temperature``) or a fixed buffer.
    """

    def __init__(self, *, temperature: float = 1.0, learnable_temperature: bool = True) -> None:
        super().__init__()
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.initial_temperature = float(temperature)
        log_t = torch.tensor(math.log(temperature), dtype=torch.float32)
        if learnable_temperature:
            self.log_temperature = nn.Parameter(log_t)
        else:
            self.register_buffer("log_temperature", log_t)

    def reset_parameters(self) -> None:
        """Back to the initial temperature (as every torch layer's ``reset_parameters`` goes back to its init)."""
        with torch.no_grad():
            self.log_temperature.fill_(math.log(self.initial_temperature))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        *lead, c, h, w = x.shape
        logits = (x / self.log_temperature.exp().to(x.dtype)).reshape(*lead, c, h * w)
        prob = torch.softmax(logits, dim=-1).reshape(*lead, c, h, w)

        def coords(n: int) -> torch.Tensor:
            return torch.linspace(-1.0, 1.0, n, dtype=x.dtype, device=x.device) if n > 1 else x.new_zeros(1)

        # Marginalise first (sum over rows / columns), then take the expectation: O(C(H+W)) products.
        ex = (prob.sum(dim=-2) * coords(w)).sum(dim=-1)
        ey = (prob.sum(dim=-1) * coords(h)).sum(dim=-1)
        return torch.stack((ex, ey), dim=-1).reshape(*lead, 2 * c)


class ChannelLayerNorm(nn.LayerNorm):
    """LayerNorm over the channels of ``[*B, C, H, W]`` at every pixel (affine size ``C``: any resolution, the
    channels-last ``LayerNorm`` of TF/JAX). Hand-written: ``nn.LayerNorm`` normalises trailing dims only."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.movedim(-3, -1)).movedim(-1, -3)


def projection(in_features: int, out_features: int) -> MLP:
    """Thesis projection ``tanh(LayerNorm(W x + b))``: normalises heterogeneous inputs (mm, rad, N, keypoints)
    and bounds the embedding to ``[-1, 1]``."""
    return MLP(in_features=int(in_features), out_features=int(out_features), num_cells=[], activation_class=nn.Tanh,
               norm_class=nn.LayerNorm, norm_kwargs={"normalized_shape": int(out_features)}, activate_last_layer=True)


def gaussian_head(in_features: int, latent_dim: int, min_std: float = 0.1) -> nn.Sequential:
    """``[mu, r] = W e + b``, ``sigma = softplus(r) + min_std``. ``min_std`` bounds each expert's precision in
    the (g)PoE and keeps the ELBO's KLs finite (PlaNet/Dreamer use 0.1).

    NormalParamExtractor's ``biased_softplus_{b}_{m}`` is ``softplus(r + inv_softplus(b - m)) + m``; with
    ``b = ln 2 + m`` the offset ``inv_softplus(ln 2)`` is exactly 0 in float32, so sigma is the same function.
    It applies softplus to a contiguous copy of ``r`` (not to the strided chunk), which rounds differently by
    at most 1 ulp. Its ``scale_lb`` clamp (1e-4) is inactive for ``min_std >= 1e-4``.
    """
    if min_std < 0:
        raise ValueError(f"min_std must be >= 0, got {min_std}")
    mapping = f"biased_softplus_{math.log(2.0) + float(min_std)}_{float(min_std)}"
    return nn.Sequential(nn.Linear(int(in_features), 2 * int(latent_dim)), NormalParamExtractor(mapping))


def _camera_trunk(in_channels: int, out_features: int, channels: Sequence[int], kernel_sizes, strides, paddings,
                  learnable_temperature: bool, keypoint_temperature: float = 1.0) -> nn.Sequential:
    channels = [int(c) for c in channels]
    if paddings is None:  # kernel // 2 keeps H / stride; border pixels still contribute keypoints
        paddings = [k // 2 for k in kernel_sizes] if isinstance(kernel_sizes, Sequence) else kernel_sizes // 2
    # ConvNet appends its norm after the activation: the channel LayerNorm as its activation_class and SiLU
    # as its norm_class give the thesis order Conv2d -> LayerNorm -> SiLU.
    convs = ConvNet(in_features=int(in_channels), depth=len(channels), num_cells=channels, kernel_sizes=kernel_sizes,
                    strides=strides, paddings=paddings, activation_class=ChannelLayerNorm,
                    activation_kwargs=[{"normalized_shape": c} for c in channels], norm_class=nn.SiLU,
                    aggregator_class=SpatialSoftmax, aggregator_kwargs={"learnable_temperature": learnable_temperature,
                                                                         "temperature": keypoint_temperature})
    return nn.Sequential(convs, projection(2 * channels[-1], out_features))


class ModalityEncoder(nn.Module):
    """One modality: ``trunk(x)`` -> embedding ``e [*B, out_features]``; with a Gaussian ``head``
    (:func:`gaussian_head`) ``forward`` returns ``(mu, sigma, e)``.

    ``in_features`` is the channel count ``C`` of an image modality (``image=True``: uint8 frames
    ``[*B, H, W, C]`` go through :class:`~peginsert.components.transforms.PixelScale`, float ``[*B, C, H, W]``
    pass as they are) or the size ``F`` of a float state ``[*B, F]``.
    """

    def __init__(self, key: str, trunk: nn.Module, *, in_features: int, out_features: int, image: bool,
                 head: nn.Module | None = None) -> None:
        super().__init__()
        self.key, self.image, self.in_features, self.out_features = key, image, int(in_features), int(out_features)
        self.trunk = trunk
        self.head = head
        self.pixel_scale = PixelScale(in_keys=[key]) if image else None

    def forward(self, x: torch.Tensor):
        c = self.in_features
        if self.image and x.dtype == torch.uint8 and x.ndim >= 3 and x.shape[-1] == c:
            x = self.pixel_scale(**{self.key: x})
        dim = -3 if self.image else -1
        if x.ndim < -dim or x.shape[dim] != c or not x.is_floating_point():
            want = f"a uint8 frame [*B, H, W, {c}] or a float image [*B, {c}, H, W]" if self.image else f"[*B, {c}]"
            raise ValueError(f"{self.key!r}: expected {want} (floating point), got shape {tuple(x.shape)} {x.dtype}")
        e = self.trunk(x)
        return e if self.head is None else (*self.head(e), e)


class MultimodalEncoder(nn.Module):
    """Modality encoders, called as ``forward(*obs)`` with the tensors in :attr:`in_keys` order (use as
    ``TensorDictModule(enc, in_keys=enc.in_keys, ...)``).

    Without ``latent_dim``: the concatenated embeddings ``[*B, out_features]``. With ``latent_dim`` (every
    encoder has a head): ``means, stds [M, *B, latent_dim]`` and ``embeddings [M, *B, embedding_dim]``, each
    embedding through a :func:`projection` where its size differs from ``embedding_dim`` (identity otherwise).
    """

    def __init__(self, encoders: Mapping[str, ModalityEncoder], *, latent_dim: int | None = None,
                 embedding_dim: int | None = None) -> None:
        super().__init__()
        self.encoders = nn.ModuleDict(encoders)
        self.in_keys = list(self.encoders)
        self.out_features = sum(e.out_features for e in self.encoders.values())
        self.latent_dim, self.embedding_dim = latent_dim, embedding_dim
        if latent_dim is not None:
            self.embedding_projections = nn.ModuleDict({
                k: nn.Identity() if e.out_features == embedding_dim else projection(e.out_features, embedding_dim)
                for k, e in self.encoders.items()})

    def forward(self, *inputs: torch.Tensor):
        if len(inputs) != len(self.in_keys):
            raise ValueError(f"expected {len(self.in_keys)} inputs in order {self.in_keys}, got {len(inputs)}")
        outs = [enc(x) for enc, x in zip(self.encoders.values(), inputs)]
        if len({tuple((o if self.latent_dim is None else o[0]).shape[:-1]) for o in outs}) != 1:
            shapes = {k: tuple(x.shape) for k, x in zip(self.in_keys, inputs)}
            raise ValueError(f"modalities disagree on batch dims: {shapes}")
        if self.latent_dim is None:
            return torch.cat(outs, dim=-1)
        means, stds, embeddings = zip(*outs)
        embeddings = [p(e) for p, e in zip(self.embedding_projections.values(), embeddings)]
        return torch.stack(means), torch.stack(stds), torch.stack(embeddings)


class ProjectedEncoder(nn.Module):
    """DeepMDP / DBC latent (thesis §4.3): the concatenated embeddings ``[e_1 | ... | e_M]`` of a
    :class:`MultimodalEncoder` "fed into the projection layer", ``z = tanh(LayerNorm(W [e_1 | ... | e_M] + b))``,
    a deterministic ``[*B, latent_dim]`` latent. Same call convention as the wrapped encoder."""

    def __init__(self, encoder: MultimodalEncoder, latent_dim: int) -> None:
        super().__init__()
        if encoder.latent_dim is not None:
            raise ValueError("ProjectedEncoder projects concatenated embeddings: pass an encoder without latent_dim")
        if int(latent_dim) < 1:
            raise ValueError(f"latent_dim must be >= 1, got {latent_dim}")
        self.encoder = encoder
        self.projection = projection(encoder.out_features, int(latent_dim))
        self.in_keys = list(encoder.in_keys)
        self.out_features = int(latent_dim)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.projection(self.encoder(*inputs))


def spec_features(observation_spec, key: str, *, image: bool = False) -> int:
    """``F`` of a state spec ``[*batch, F]``, or ``C`` of an image spec: uint8 ``[*batch, H, W, C]`` (raw env
    frames) or float ``[*batch, C, H, W]`` (pixel-scaled); the batch dims are ``observation_spec.shape``."""
    if key not in observation_spec.keys():
        raise ValueError(f"observation key {key!r} not in the observation spec: {list(observation_spec.keys())}")
    spec, rank, batch = observation_spec[key], 3 if image else 1, len(observation_spec.shape)
    shape = tuple(spec.shape)[batch:]
    if len(shape) != rank:
        raise ValueError(f"{key!r}: expected a spec of rank {rank} after {batch} batch dims, got {tuple(spec.shape)}")
    return int(shape[-1] if image and spec.dtype == torch.uint8 else shape[0])


def make_multimodal_encoder(
    observation_spec,
    *,
    image_keys: Sequence[str] = CAMERA_KEYS,
    state_keys: Sequence[str] = STATE_KEYS,
    image_channels: Sequence[int] = THESIS_IMAGE_CHANNELS,
    kernel_sizes: int | Sequence[int] = 3,
    strides: int | Sequence[int] = (2, 2, 2, 1),
    paddings: int | Sequence[int] | None = None,
    image_out: int = 128,
    state_out: int = 64,
    state_hidden: Sequence[int] | None = None,
    latent_dim: int | None = None,
    embedding_dim: int = 128,
    min_std: float = 0.1,
    learnable_temperature: bool = True,
    keypoint_temperature: float = 1.0,
) -> MultimodalEncoder:
    """The :class:`MultimodalEncoder` of SAC (``latent_dim=None``) or MVDeepMDP from a ``Composite`` spec.

    Modality order: ``image_keys`` then ``state_keys``. Cameras: conv ``image_channels`` with per-layer (or
    common) ``kernel_sizes``, ``strides`` (64x64 -> 8x8, 128x128 -> 16x16 by default) and ``paddings``
    (None: ``kernel // 2``), keypoints (spatial softmax, initial temperature ``keypoint_temperature``) projected to
    ``image_out``. States: a projection to ``state_out``, or
    with ``state_hidden`` an LN+SiLU MLP whose last layer is the embedding. ``latent_dim``: Gaussian heads
    (``min_std``) and embeddings brought to ``embedding_dim``.
    """
    keys = [*image_keys, *state_keys]
    if not keys or len(set(keys)) != len(keys):
        raise ValueError(f"need at least one modality, each key once: image_keys {image_keys}, state_keys {state_keys}")
    encoders = {}
    for key in keys:
        image = key in image_keys
        f = spec_features(observation_spec, key, image=image)
        if image:
            trunk, out = _camera_trunk(f, image_out, image_channels, kernel_sizes, strides, paddings,
                                       learnable_temperature, keypoint_temperature), int(image_out)
        elif state_hidden is None:
            trunk, out = projection(f, state_out), int(state_out)
        else:
            trunk, out = ln_silu_mlp(f, state_hidden), int(list(state_hidden)[-1])
        head = None if latent_dim is None else gaussian_head(out, latent_dim, min_std)
        encoders[key] = ModalityEncoder(key, trunk, in_features=f, out_features=out, image=image, head=head)
    return MultimodalEncoder(encoders, latent_dim=latent_dim, embedding_dim=embedding_dim if latent_dim else None)
