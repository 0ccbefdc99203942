"""Observation encoders for multimodal insertion (thesis §3.4 and §4.1.3).

Deterministic encoders (SAC, chapter 3)::

    camera_k  [*B, C, H, W] float in [-0.5, 0.5]
        -> 4 x (Conv2d -> LayerNorm(channels) -> SiLU)        channels 32-64-128-256
        -> SpatialSoftmax                                     [*B, 2 * 256]
        -> Projection = Linear -> LayerNorm -> tanh           [*B, 128]
    pose / twist / wrench (or `state`)  [*B, F]
        -> Projection = Linear -> LayerNorm -> tanh           [*B, 64]
    MultimodalEncoder: concatenation of the above, in `in_keys` order.

Stochastic encoders (MVDeepMDP, chapter 4)::

    image: ConvEncoder trunk -> e [*B, 128]               -> GaussianHead -> (mu, sigma) [*B, 128]
    state: 2 x (Linear(512) -> LayerNorm -> SiLU) -> e    -> GaussianHead -> (mu, sigma) [*B, 128]
    MultimodalStochasticEncoder: stacks the modalities -> means/stds [M, *B, D], embeddings [M, *B, E]
    (E made equal by a Projection where an encoder's embedding size differs),
    ready for ``fusion(means, stds, embeddings)``.

All modules are plain ``nn.Module`` with explicit keyword arguments (hydra builds them with
``_target_``); shapes come from the env's observation spec through :func:`image_shape_from_spec`,
:func:`feature_dim_from_spec` and the ``make_*`` factories, never from config files.

TorchRL 0.14.1 / tensordict 0.14.3 ship no spatial-softmax layer (checked by grepping their installed
sources for "SpatialSoftmax"/"spatial_softmax"), hence the one here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "SpatialSoftmax",
    "ChannelLayerNorm",
    "Projection",
    "ConvEncoder",
    "StateProjection",
    "MultimodalEncoder",
    "GaussianHead",
    "StochasticImageEncoder",
    "StochasticStateEncoder",
    "ln_silu_mlp",
    "MultimodalStochasticEncoder",
    "image_shape_from_spec",
    "feature_dim_from_spec",
    "make_multimodal_encoder",
    "make_multimodal_stochastic_encoder",
    "THESIS_IMAGE_CHANNELS",
    "CPU_IMAGE_CHANNELS",
]

#: Filter sizes of the thesis CNN (§3.4).
THESIS_IMAGE_CHANNELS: tuple[int, ...] = (32, 64, 128, 256)
#: A cheaper preset for CPU-only training. Forward+backward of one ConvEncoder on 128 images 64x64,
#: 2 CPU cores, torch 2.14.1: ~31 ms (32k params) vs ~143 ms for the thesis channels (455k params).
CPU_IMAGE_CHANNELS: tuple[int, ...] = (16, 32, 32, 32)


def _as_tuple(value: int | Sequence[int], n: int, what: str) -> tuple[int, ...]:
    if isinstance(value, int):
        return (value,) * n
    value = tuple(int(v) for v in value)
    if len(value) != n:
        raise ValueError(f"{what} must be an int or a sequence of {n} ints (one per conv layer), got {value}")
    return value


def _check_key(key: str) -> str:
    # nn.ModuleDict keys must be plain strings without "." (they become attribute paths).
    if not isinstance(key, str) or not key or "." in key:
        raise ValueError(f"observation key must be a non-empty str without '.', got {key!r}")
    return key


# --------------------------------------------------------------------------------------------------
# building blocks
# --------------------------------------------------------------------------------------------------


class SpatialSoftmax(nn.Module):
    r"""Spatial soft-argmax (Levine, Finn, Darrell, Abbeel 2016, "End-to-end training of deep
    visuomotor policies").

    For every channel ``c`` of a feature map ``a`` of size ``H x W``:

    .. math::
        s_{cij} = \frac{\exp(a_{cij} / T)}{\sum_{i'j'} \exp(a_{ci'j'} / T)}, \qquad
        f_c^x = \sum_{ij} s_{cij}\, x_j, \qquad f_c^y = \sum_{ij} s_{cij}\, y_i,

    with pixel coordinates ``x_j = -1 + 2 j / (W - 1)`` (column ``j``) and ``y_i = -1 + 2 i / (H - 1)``
    (row ``i``), i.e. the image spans ``[-1, 1]`` on both axes (a size-1 axis maps to 0).

    Input ``[*B, C, H, W]`` -> output ``[*B, 2 C]`` ordered per channel ``(x_0, y_0, x_1, y_1, ...)``.
    The output size does not depend on ``H, W``, so the same module works at any resolution.

    Args:
        temperature: initial softmax temperature ``T`` (> 0).
        learnable_temperature: if True, ``log T`` is a learned scalar (Levine's learned alpha);
            otherwise ``T`` is a fixed buffer.
    """

    def __init__(self, *, temperature: float = 1.0, learnable_temperature: bool = True) -> None:
        super().__init__()
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        log_t = torch.tensor(math.log(temperature), dtype=torch.float32)
        if learnable_temperature:
            self.log_temperature = nn.Parameter(log_t)
        else:
            self.register_buffer("log_temperature", log_t)

    @property
    def temperature(self) -> torch.Tensor:
        return self.log_temperature.exp()

    @staticmethod
    def _coords(n: int, like: torch.Tensor) -> torch.Tensor:
        if n == 1:
            return torch.zeros(1, dtype=like.dtype, device=like.device)
        return torch.linspace(-1.0, 1.0, n, dtype=like.dtype, device=like.device)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim < 3:
            raise ValueError(
                f"SpatialSoftmax expects [*B, C, H, W] (or [C, H, W]), got shape {tuple(x.shape)}"
            )
        *lead, c, h, w = x.shape
        logits = (x / self.temperature.to(x.dtype)).reshape(*lead, c, h * w)
        prob = torch.softmax(logits, dim=-1).reshape(*lead, c, h, w)
        # Marginalise first (sum over rows / columns), then take the expectation: O(C(H+W)) products.
        ex = (prob.sum(dim=-2) * self._coords(w, x)).sum(dim=-1)  # [*B, C]
        ey = (prob.sum(dim=-1) * self._coords(h, x)).sum(dim=-1)  # [*B, C]
        return torch.stack((ex, ey), dim=-1).reshape(*lead, 2 * c)

    def extra_repr(self) -> str:
        learn = isinstance(self.log_temperature, nn.Parameter)
        return f"temperature={self.temperature.item():.3g}, learnable_temperature={learn}"


class ChannelLayerNorm(nn.Module):
    r"""LayerNorm over the channel axis of an NCHW map, independently at every pixel.

    .. math:: y_{:,ij} = \gamma \odot \frac{a_{:,ij} - \mu_{ij}}{\sqrt{\sigma^2_{ij} + \epsilon}} + \beta,
              \quad \mu_{ij}, \sigma^2_{ij} \text{ over the } C \text{ channels}

    Why per pixel over channels rather than over ``(C, H, W)``: the affine parameters then have size
    ``C`` only, so one module works for every input resolution (64x64 CPU preset, 128x128 thesis
    preset) without knowing ``H, W`` at construction, and it is exactly what a channels-last
    ``LayerNorm(axis=-1)`` computes in the TF/JAX implementations the thesis' model descends from
    (ConvNeXt-style). ``nn.GroupNorm(1, C)`` would be the ``(C, H, W)`` alternative.
    """

    def __init__(self, num_channels: int, *, eps: float = 1e-5) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(num_channels, eps=eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # NCHW -> NHWC -> normalise last dim -> NCHW. The result is channels_last in memory, which
        # oneDNN / cuDNN convolutions consume without a further copy.
        return self.norm(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class Projection(nn.Module):
    r"""Thesis projection layer: ``tanh(LayerNorm(W x + b))`` -> ``[*B, out_features]`` in ``[-1, 1]``.

    The LayerNorm normalises heterogeneous inputs (mm, rad, N, spatial-softmax coordinates) and the
    tanh bounds the embedding, which keeps the actor/critic inputs on a common scale.
    """

    def __init__(self, *, in_features: int, out_features: int, name: str = "input") -> None:
        super().__init__()
        self.in_features = int(in_features)
        self.out_features = int(out_features)
        self.name = name
        self.linear = nn.Linear(self.in_features, self.out_features)
        self.norm = nn.LayerNorm(self.out_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.norm(self.linear(x)))


def _check_state_input(x: torch.Tensor, in_features: int, name: str) -> None:
    if x.ndim < 1 or x.shape[-1] != in_features:
        raise ValueError(f"{name!r}: expected a state tensor [*B, {in_features}], got shape {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name!r}: expected a floating-point tensor, got dtype {x.dtype}")


# --------------------------------------------------------------------------------------------------
# deterministic encoders (SAC)
# --------------------------------------------------------------------------------------------------


class ConvEncoder(nn.Module):
    r"""Per-camera CNN of thesis §3.4.

    ``x [*B, C, H, W]`` (float, pixels scaled to ``[-0.5, 0.5]``) ::

        h_0 = x
        h_l = SiLU(ChannelLayerNorm(Conv2d_l(h_{l-1})))       l = 1..L, channels[l-1] filters
        k   = SpatialSoftmax(h_L)                              [*B, 2 * channels[-1]]
        e   = tanh(LayerNorm(W k + b))                         [*B, out_features]

    Args:
        in_channels: image channels ``C`` (3 for RGB).
        image_size: optional ``H`` or ``(H, W)``; when given, inputs of another size are rejected
            (the network itself works at any resolution thanks to the spatial softmax).
        channels: filters per conv layer; thesis (32, 64, 128, 256), CPU preset (16, 32, 32, 32).
        kernel_sizes, strides: per layer (an int applies to all). Defaults 3 and (2, 2, 2, 1):
            64x64 -> 32 -> 16 -> 8 -> 8 and 128x128 -> 64 -> 32 -> 16 -> 16 with the default padding ``k // 2``.
        paddings: per layer; None means ``kernel // 2`` (keeps H/stride, border pixels still
            contribute keypoints).
        out_features: embedding size (thesis 128). 0 or None drops the projection and returns the
            raw ``2 * channels[-1]`` keypoints.
        temperature, learnable_temperature: passed to :class:`SpatialSoftmax`.
        name: observation key, used in error messages.
    """

    def __init__(
        self,
        *,
        in_channels: int = 3,
        image_size: int | Sequence[int] | None = None,
        channels: Sequence[int] = THESIS_IMAGE_CHANNELS,
        kernel_sizes: int | Sequence[int] = 3,
        strides: int | Sequence[int] = (2, 2, 2, 1),
        paddings: int | Sequence[int] | None = None,
        out_features: int | None = 128,
        temperature: float = 1.0,
        learnable_temperature: bool = True,
        name: str = "image",
    ) -> None:
        super().__init__()
        channels = tuple(int(c) for c in channels)
        if not channels:
            raise ValueError("channels must contain at least one conv layer")
        n = len(channels)
        kernel_sizes = _as_tuple(kernel_sizes, n, "kernel_sizes")
        strides = _as_tuple(strides, n, "strides")
        paddings = (
            tuple(k // 2 for k in kernel_sizes) if paddings is None else _as_tuple(paddings, n, "paddings")
        )
        if image_size is not None:
            image_size = (
                (int(image_size),) * 2 if isinstance(image_size, int) else tuple(int(s) for s in image_size)
            )
            if len(image_size) != 2:
                raise ValueError(f"image_size must be H or (H, W), got {image_size}")
        self.in_channels = int(in_channels)
        self.image_size = image_size
        self.channels = channels
        self.kernel_sizes, self.strides, self.paddings = kernel_sizes, strides, paddings
        self.name = name

        layers: list[nn.Module] = []
        c_prev = self.in_channels
        for c, k, s, p in zip(channels, kernel_sizes, strides, paddings):
            layers += [
                nn.Conv2d(c_prev, c, kernel_size=k, stride=s, padding=p),
                ChannelLayerNorm(c),
                nn.SiLU(),
            ]
            c_prev = c
        self.convs = nn.Sequential(*layers)
        self.spatial_softmax = SpatialSoftmax(
            temperature=temperature, learnable_temperature=learnable_temperature
        )
        self.keypoint_features = 2 * channels[-1]
        if out_features:
            self.projection: nn.Module = Projection(
                in_features=self.keypoint_features, out_features=int(out_features)
            )
            self.out_features = int(out_features)
        else:
            self.projection = nn.Identity()
            self.out_features = self.keypoint_features
        if image_size is not None:
            h, w = self.feature_map_size(image_size)
            if h < 1 or w < 1:
                raise ValueError(f"{name!r}: image_size {image_size} is too small for strides {strides}")

    def feature_map_size(self, image_size: int | Sequence[int]) -> tuple[int, int]:
        """Spatial size ``(H_L, W_L)`` of the last conv map for an input of ``image_size``."""
        h, w = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
        for k, s, p in zip(self.kernel_sizes, self.strides, self.paddings):
            h = (h + 2 * p - k) // s + 1
            w = (w + 2 * p - k) // s + 1
        return h, w

    def _check_input(self, x: torch.Tensor) -> None:
        if x.ndim < 3:
            raise ValueError(
                f"{self.name!r}: expected an image [*B, {self.in_channels}, H, W], got shape {tuple(x.shape)}"
            )
        if x.shape[-3] != self.in_channels:
            hint = (
                " (channels-last input? apply the pixel-scaling transform first)"
                if x.shape[-1] == self.in_channels
                else ""
            )
            raise ValueError(
                f"{self.name!r}: expected {self.in_channels} channels at dim -3, got shape {tuple(x.shape)}{hint}"
            )
        if self.image_size is not None and tuple(x.shape[-2:]) != self.image_size:
            raise ValueError(
                f"{self.name!r}: expected spatial size {self.image_size}, got shape {tuple(x.shape)}"
            )
        if not x.is_floating_point():
            raise ValueError(
                f"{self.name!r}: expected float pixels in [-0.5, 0.5], got dtype {x.dtype} "
                "(apply the pixel-scaling transform first)"
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self._check_input(x)
        lead = x.shape[:-3]
        h = self.convs(x.reshape(-1, *x.shape[-3:]))
        e = self.projection(self.spatial_softmax(h))
        return e.reshape(*lead, self.out_features)


class StateProjection(Projection):
    """State modality embedding (thesis §3.4): ``tanh(LayerNorm(W s + b))`` -> ``[*B, 64]``."""

    def __init__(self, *, in_features: int, out_features: int = 64, name: str = "state") -> None:
        super().__init__(in_features=in_features, out_features=out_features, name=name)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_state_input(x, self.in_features, self.name)
        return super().forward(x)


class _MultiModalBase(nn.Module):
    """Shared plumbing: an ``nn.ModuleDict`` of per-key encoders and a fixed key order."""

    def __init__(self, encoders: Mapping[str, nn.Module], in_keys: Sequence[str] | None) -> None:
        super().__init__()
        if not encoders:
            raise ValueError("at least one modality encoder is required")
        in_keys = list(encoders.keys()) if in_keys is None else list(in_keys)
        for k in in_keys:
            _check_key(k)
        if sorted(in_keys) != sorted(encoders.keys()) or len(set(in_keys)) != len(in_keys):
            raise ValueError(
                f"in_keys {in_keys} must list each encoder key exactly once: {list(encoders.keys())}"
            )
        # ModuleDict built in `in_keys` order, so iteration order == input order == state_dict order.
        self.encoders = nn.ModuleDict({k: encoders[k] for k in in_keys})
        self._in_keys = tuple(in_keys)

    @property
    def in_keys(self) -> list[str]:
        """Observation keys in the order ``forward`` takes them (use as TensorDictModule in_keys)."""
        return list(self._in_keys)

    def _pairs(self, inputs: Sequence[torch.Tensor]):
        if len(inputs) != len(self._in_keys):
            raise ValueError(
                f"{type(self).__name__} expects {len(self._in_keys)} inputs in order {list(self._in_keys)}, "
                f"got {len(inputs)}"
            )
        return zip(self._in_keys, inputs)

    def _from_mapping(self, inputs: Mapping[str, torch.Tensor]) -> list[torch.Tensor]:
        missing = [k for k in self._in_keys if k not in inputs.keys()]
        if missing:
            raise ValueError(f"missing observation keys {missing}; expected {list(self._in_keys)}")
        return [inputs[k] for k in self._in_keys]


class MultimodalEncoder(_MultiModalBase):
    r"""Concatenation of per-modality embeddings (thesis §3.4, Fig. 3.9).

    .. math:: e = [\,\mathrm{enc}_{k_1}(o_{k_1}) \,\|\, \dots \,\|\, \mathrm{enc}_{k_M}(o_{k_M})\,]

    ``forward(*obs)`` takes the tensors positionally in :attr:`in_keys` order and returns
    ``[*B, out_features]``; :meth:`forward_dict` takes a mapping (dict or TensorDict) and returns
    the per-modality embeddings. Wrap for TorchRL with::

        TensorDictModule(enc, in_keys=enc.in_keys, out_keys=["embedding"])

    Args:
        encoders: observation key -> module with an ``out_features`` attribute.
        in_keys: input order; default the mapping's order. The factory uses image keys then state
            keys, each in the order given.
    """

    def __init__(self, *, encoders: Mapping[str, nn.Module], in_keys: Sequence[str] | None = None) -> None:
        super().__init__(encoders, in_keys)
        self.out_features = sum(int(m.out_features) for m in self.encoders.values())

    def forward_dict(self, inputs: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Per-modality embeddings ``{key: [*B, E_key]}`` (MVDeepMDP-style consumers, t-SNE, probes)."""
        return {k: self.encoders[k](x) for k, x in self._pairs(self._from_mapping(inputs))}

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        embeddings = [self.encoders[k](x) for k, x in self._pairs(inputs)]
        batch = {tuple(e.shape[:-1]) for e in embeddings}
        if len(batch) != 1:
            shapes = {k: tuple(x.shape) for k, x in zip(self._in_keys, inputs)}
            raise ValueError(f"modalities disagree on batch dims: {shapes}")
        return torch.cat(embeddings, dim=-1)

    def as_tensordict_module(self, out_key: str = "embedding"):
        from tensordict.nn import TensorDictModule

        return TensorDictModule(self, in_keys=self.in_keys, out_keys=[out_key])


# --------------------------------------------------------------------------------------------------
# stochastic encoders (MVDeepMDP)
# --------------------------------------------------------------------------------------------------


class GaussianHead(nn.Module):
    r"""Diagonal Gaussian parameters from features: ``[mu, r] = W e + b``.

    ``std_parameterization="softplus"`` (default):
    :math:`\sigma = \mathrm{softplus}(r) + \sigma_{min}` — smooth and strictly positive with no
    saturated region pushing gradients to zero, while ``min_std`` bounds each modality's precision
    :math:`1/\sigma^2` so one over-confident expert cannot dominate the (g)PoE product and the KL
    terms of the ELBO stay finite (PlaNet/Dreamer use the same form with 0.1).

    ``std_parameterization="tanh_log_std"``:
    :math:`\log\sigma = l_{min} + \tfrac12 (l_{max} - l_{min})(\tanh r + 1)` with
    ``log_std_bounds=(l_min, l_max)`` — the SAC-actor style bounded log-std.

    Returns ``(mean, std)``, each ``[*B, out_features]``.
    """

    def __init__(
        self,
        *,
        in_features: int,
        out_features: int = 128,
        std_parameterization: str = "softplus",
        min_std: float = 0.1,
        log_std_bounds: Sequence[float] = (-5.0, 2.0),
    ) -> None:
        super().__init__()
        if std_parameterization not in ("softplus", "tanh_log_std"):
            raise ValueError(
                f"std_parameterization must be 'softplus' or 'tanh_log_std', got {std_parameterization!r}"
            )
        if std_parameterization == "softplus" and min_std < 0:
            raise ValueError(f"min_std must be >= 0, got {min_std}")
        lo, hi = (float(b) for b in log_std_bounds)
        if not lo < hi:
            raise ValueError(f"log_std_bounds must be (low, high) with low < high, got {log_std_bounds}")
        self.in_features = int(in_features)
        self.out_features = int(out_features)
        self.std_parameterization = std_parameterization
        self.min_std = float(min_std)
        self.log_std_bounds = (lo, hi)
        self.linear = nn.Linear(self.in_features, 2 * self.out_features)

    def forward(self, e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = self.linear(e).chunk(2, dim=-1)
        if self.std_parameterization == "softplus":
            std = F.softplus(raw) + self.min_std
        else:
            lo, hi = self.log_std_bounds
            std = (lo + 0.5 * (hi - lo) * (torch.tanh(raw) + 1.0)).exp()
        return mean, std


class StochasticImageEncoder(nn.Module):
    r"""Image modality encoder of MVDeepMDP: :class:`ConvEncoder` trunk -> :class:`GaussianHead`.

    ``e = ConvEncoder(x)`` ([*B, embedding_dim], tanh-bounded), ``(mu, sigma) = GaussianHead(e)``
    ([*B, latent_dim] each). ``forward`` returns ``(mean, std, embedding)``; the embedding is what
    the gPoE weight network consumes.
    """

    def __init__(
        self,
        *,
        in_channels: int = 3,
        image_size: int | Sequence[int] | None = None,
        channels: Sequence[int] = THESIS_IMAGE_CHANNELS,
        kernel_sizes: int | Sequence[int] = 3,
        strides: int | Sequence[int] = (2, 2, 2, 1),
        paddings: int | Sequence[int] | None = None,
        embedding_dim: int = 128,
        latent_dim: int = 128,
        std_parameterization: str = "softplus",
        min_std: float = 0.1,
        log_std_bounds: Sequence[float] = (-5.0, 2.0),
        learnable_temperature: bool = True,
        name: str = "image",
    ) -> None:
        super().__init__()
        self.trunk = ConvEncoder(
            in_channels=in_channels,
            image_size=image_size,
            channels=channels,
            kernel_sizes=kernel_sizes,
            strides=strides,
            paddings=paddings,
            out_features=embedding_dim,
            learnable_temperature=learnable_temperature,
            name=name,
        )
        self.head = GaussianHead(
            in_features=self.trunk.out_features,
            out_features=latent_dim,
            std_parameterization=std_parameterization,
            min_std=min_std,
            log_std_bounds=log_std_bounds,
        )
        self.name = name
        self.embedding_dim = self.trunk.out_features
        self.latent_dim = int(latent_dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        e = self.trunk(x)
        mean, std = self.head(e)
        return mean, std, e


def ln_silu_mlp(in_features: int, hidden_sizes: Sequence[int]) -> tuple[nn.Sequential, int]:
    """(Linear -> LayerNorm -> SiLU) x len(hidden_sizes), the MVDeepMDP block (thesis §4.1.3); returns
    the network and its output width."""
    hidden_sizes = tuple(int(h) for h in hidden_sizes)
    if not hidden_sizes:
        raise ValueError("hidden_sizes must contain at least one layer")
    layers: list[nn.Module] = []
    prev = int(in_features)
    for h in hidden_sizes:
        layers += [nn.Linear(prev, h), nn.LayerNorm(h), nn.SiLU()]
        prev = h
    return nn.Sequential(*layers), prev


class StochasticStateEncoder(nn.Module):
    r"""State modality encoder of MVDeepMDP (thesis §4.1.3).

    ``h_0 = s``, ``h_l = SiLU(LayerNorm(W_l h_{l-1} + b_l))`` for ``hidden_sizes`` (2 x 512),
    ``e = h_L``, ``(mu, sigma) = GaussianHead(e)``. LayerNorm + SiLU because §4.1.3 applies them "to
    all neural networks in MVDeepMDP" (the ReLU MLPs of §3.4 are the SAC actor/critic, not this).
    The first LayerNorm also normalises the raw physical units (mm, rad, N) of the state.
    ``forward`` returns ``(mean, std, embedding)`` with ``embedding = e`` ([*B, hidden_sizes[-1]]).
    """

    def __init__(
        self,
        *,
        in_features: int,
        hidden_sizes: Sequence[int] = (512, 512),
        latent_dim: int = 128,
        std_parameterization: str = "softplus",
        min_std: float = 0.1,
        log_std_bounds: Sequence[float] = (-5.0, 2.0),
        name: str = "state",
    ) -> None:
        super().__init__()
        self.mlp, prev = ln_silu_mlp(in_features, hidden_sizes)
        self.head = GaussianHead(
            in_features=prev,
            out_features=latent_dim,
            std_parameterization=std_parameterization,
            min_std=min_std,
            log_std_bounds=log_std_bounds,
        )
        self.in_features = int(in_features)
        self.name = name
        self.embedding_dim = prev
        self.latent_dim = int(latent_dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        _check_state_input(x, self.in_features, self.name)
        e = self.mlp(x)
        mean, std = self.head(e)
        return mean, std, e


class MultimodalStochasticEncoder(_MultiModalBase):
    r"""Per-modality stochastic encoders stacked along a leading modality axis (thesis ch. 4).

    For modalities ``k_1..k_M`` (in :attr:`in_keys` order)::

        means      [M, *B, D]   mu_i(x_i)
        stds       [M, *B, D]   sigma_i(x_i) > 0
        embeddings [M, *B, E]   P_i(e_i(x_i)),  P_i = Projection (Linear+LayerNorm+tanh) where
                                the encoder's embedding size != E, identity otherwise

    so a fusion module can be called as ``fusion(means, stds, embeddings)``. All encoders must have
    the same ``latent_dim`` ``D``. ``forward(*obs)`` takes tensors positionally in :attr:`in_keys`
    order; :meth:`forward_dict` takes a mapping and returns ``{key: (mean, std, embedding)}`` with
    the projected embeddings.

    Args:
        encoders: key -> module returning ``(mean, std, embedding)`` with ``latent_dim`` and
            ``embedding_dim`` attributes.
        in_keys: stacking order; default the mapping's order.
        embedding_dim: common ``E``; None means all encoders must already agree.
    """

    def __init__(
        self,
        *,
        encoders: Mapping[str, nn.Module],
        in_keys: Sequence[str] | None = None,
        embedding_dim: int | None = 128,
    ) -> None:
        super().__init__(encoders, in_keys)
        latent = {k: int(m.latent_dim) for k, m in self.encoders.items()}
        if len(set(latent.values())) != 1:
            raise ValueError(f"all modalities need the same latent_dim to be stacked, got {latent}")
        self.latent_dim = next(iter(latent.values()))
        emb = {k: int(m.embedding_dim) for k, m in self.encoders.items()}
        if embedding_dim is None:
            if len(set(emb.values())) != 1:
                raise ValueError(f"embedding sizes differ {emb}; pass embedding_dim to project them")
            embedding_dim = next(iter(emb.values()))
        self.embedding_dim = int(embedding_dim)
        self.embedding_projections = nn.ModuleDict(
            {
                k: (
                    nn.Identity()
                    if emb[k] == self.embedding_dim
                    else Projection(in_features=emb[k], out_features=self.embedding_dim, name=k)
                )
                for k in self._in_keys
            }
        )

    @property
    def num_modalities(self) -> int:
        return len(self._in_keys)

    def _encode(self, key: str, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        mean, std, e = self.encoders[key](x)
        return mean, std, self.embedding_projections[key](e)

    def forward_dict(self, inputs: Mapping[str, torch.Tensor]) -> dict[str, tuple[torch.Tensor, ...]]:
        return {k: self._encode(k, x) for k, x in self._pairs(self._from_mapping(inputs))}

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        outs = [self._encode(k, x) for k, x in self._pairs(inputs)]
        batch = {tuple(o[0].shape[:-1]) for o in outs}
        if len(batch) != 1:
            shapes = {k: tuple(x.shape) for k, x in zip(self._in_keys, inputs)}
            raise ValueError(f"modalities disagree on batch dims: {shapes}")
        means, stds, embeddings = (torch.stack(t, dim=0) for t in zip(*outs))
        return means, stds, embeddings

    def as_tensordict_module(self, out_keys: Sequence[str] = ("means", "stds", "embeddings")):
        """``TensorDictModule`` writing ``[*B, M, D]`` / ``[*B, M, E]`` (modality axis at -2).

        A TensorDict's entries must start with its batch dims, so the stacked ``[M, *B, D]``
        layout cannot be stored as is; ``x.movedim(-2, 0)`` recovers it for ``fusion``.
        """
        from tensordict.nn import TensorDictModule

        return TensorDictModule(_ModalityLast(self), in_keys=self.in_keys, out_keys=list(out_keys))


class _ModalityLast(nn.Module):
    """Adapter: ``[M, *B, F]`` outputs -> ``[*B, M, F]`` for storage in a TensorDict of batch ``B``."""

    def __init__(self, encoder: MultimodalStochasticEncoder) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(t.movedim(0, -2) for t in self.encoder(*inputs))


# --------------------------------------------------------------------------------------------------
# spec helpers and factories
# --------------------------------------------------------------------------------------------------


def image_shape_from_spec(
    spec, *, batch_ndim: int = 0, channels_last: bool | None = None
) -> tuple[int, int, int]:
    """``(C, H, W)`` of an image observation spec (TorchRL ``TensorSpec``).

    ``batch_ndim`` leading dims (the env's batch size, ``Composite.shape``) are dropped. Layout: if
    ``channels_last`` is None, a uint8 spec is taken as raw channels-last ``[H, W, C]`` (what the env
    emits) and a floating spec as channels-first ``[C, H, W]`` (after the pixel-scaling transform).
    """
    shape = tuple(spec.shape)[batch_ndim:]
    if len(shape) != 3:
        raise ValueError(
            f"image spec must be rank 3 after {batch_ndim} batch dims, got shape {tuple(spec.shape)}"
        )
    if channels_last is None:
        channels_last = spec.dtype == torch.uint8
    if channels_last:
        h, w, c = shape
    else:
        c, h, w = shape
    return int(c), int(h), int(w)


def feature_dim_from_spec(spec, *, batch_ndim: int = 0) -> int:
    """Feature size ``F`` of a vector observation spec ``[*batch, F]``."""
    shape = tuple(spec.shape)[batch_ndim:]
    if len(shape) != 1:
        raise ValueError(
            f"state spec must be rank 1 after {batch_ndim} batch dims, got shape {tuple(spec.shape)}"
        )
    return int(shape[0])


def _spec_of(observation_spec, key: str):
    if key not in observation_spec.keys():
        raise ValueError(
            f"observation key {key!r} not in the observation spec: {list(observation_spec.keys())}"
        )
    return observation_spec[key]


def make_multimodal_encoder(
    observation_spec,
    *,
    image_keys: Sequence[str] = ("camera_0", "camera_1"),
    state_keys: Sequence[str] = ("pose", "twist", "wrench"),
    image_channels: Sequence[int] = THESIS_IMAGE_CHANNELS,
    image_out: int = 128,
    state_out: int = 64,
    kernel_sizes: int | Sequence[int] = 3,
    strides: int | Sequence[int] = (2, 2, 2, 1),
    paddings: int | Sequence[int] | None = None,
    learnable_temperature: bool = True,
    channels_last: bool | None = None,
    check_image_size: bool = False,
) -> MultimodalEncoder:
    """Build the SAC :class:`MultimodalEncoder` from a TorchRL ``Composite`` observation spec.

    One :class:`ConvEncoder` per image key (``C`` from the spec, see :func:`image_shape_from_spec`)
    and one :class:`StateProjection` per state key (``F`` from the spec: 6 for pose/twist/wrench,
    18 for a grouped ``state``). Input order: ``image_keys`` then ``state_keys``.
    ``check_image_size`` makes the encoders reject inputs whose ``H, W`` differ from the spec.
    """
    batch_ndim = len(observation_spec.shape)
    encoders: dict[str, nn.Module] = {}
    for key in image_keys:
        c, h, w = image_shape_from_spec(
            _spec_of(observation_spec, _check_key(key)), batch_ndim=batch_ndim, channels_last=channels_last
        )
        encoders[key] = ConvEncoder(
            in_channels=c,
            image_size=(h, w) if check_image_size else None,
            channels=image_channels,
            kernel_sizes=kernel_sizes,
            strides=strides,
            paddings=paddings,
            out_features=image_out,
            learnable_temperature=learnable_temperature,
            name=key,
        )
    for key in state_keys:
        f = feature_dim_from_spec(_spec_of(observation_spec, _check_key(key)), batch_ndim=batch_ndim)
        encoders[key] = StateProjection(in_features=f, out_features=state_out, name=key)
    return MultimodalEncoder(encoders=encoders, in_keys=[*image_keys, *state_keys])


def make_multimodal_stochastic_encoder(
    observation_spec,
    *,
    image_keys: Sequence[str] = ("camera_0", "camera_1"),
    state_keys: Sequence[str] = ("pose", "twist", "wrench"),
    latent_dim: int = 128,
    embedding_dim: int = 128,
    image_channels: Sequence[int] = THESIS_IMAGE_CHANNELS,
    kernel_sizes: int | Sequence[int] = 3,
    strides: int | Sequence[int] = (2, 2, 2, 1),
    paddings: int | Sequence[int] | None = None,
    state_hidden: Sequence[int] = (512, 512),
    std_parameterization: str = "softplus",
    min_std: float = 0.1,
    log_std_bounds: Sequence[float] = (-5.0, 2.0),
    learnable_temperature: bool = True,
    channels_last: bool | None = None,
    check_image_size: bool = False,
) -> MultimodalStochasticEncoder:
    """Build the MVDeepMDP :class:`MultimodalStochasticEncoder` from a ``Composite`` observation spec.

    Image keys get :class:`StochasticImageEncoder` (trunk embedding = ``embedding_dim``), state keys
    :class:`StochasticStateEncoder` (``state_hidden`` MLP; its ``state_hidden[-1]`` embedding is
    projected to ``embedding_dim``). Stacking order: ``image_keys`` then ``state_keys``.
    """
    batch_ndim = len(observation_spec.shape)
    head = dict(std_parameterization=std_parameterization, min_std=min_std, log_std_bounds=log_std_bounds)
    encoders: dict[str, nn.Module] = {}
    for key in image_keys:
        c, h, w = image_shape_from_spec(
            _spec_of(observation_spec, _check_key(key)), batch_ndim=batch_ndim, channels_last=channels_last
        )
        encoders[key] = StochasticImageEncoder(
            in_channels=c,
            image_size=(h, w) if check_image_size else None,
            channels=image_channels,
            kernel_sizes=kernel_sizes,
            strides=strides,
            paddings=paddings,
            embedding_dim=embedding_dim,
            latent_dim=latent_dim,
            learnable_temperature=learnable_temperature,
            name=key,
            **head,
        )
    for key in state_keys:
        f = feature_dim_from_spec(_spec_of(observation_spec, _check_key(key)), batch_ndim=batch_ndim)
        encoders[key] = StochasticStateEncoder(
            in_features=f, hidden_sizes=state_hidden, latent_dim=latent_dim, name=key, **head
        )
    return MultimodalStochasticEncoder(
        encoders=encoders, in_keys=[*image_keys, *state_keys], embedding_dim=embedding_dim
    )
