"""Observation transforms for the insertion task, written the TorchRL way.

* :class:`ImageDownsample` - integer-factor area downsampling, then a square resize (thesis §3.1:
  raw 1024x512 -> /8 -> 128x64 -> 128x128). uint8 HWC in, uint8 HWC out: it runs inside the env,
  so the replay buffer stores small uint8 frames.
* :class:`PixelScale` - uint8 HWC -> float32 CHW in [-0.5, 0.5] (``x / 255 - 0.5``, thesis §3.4). Runs
  at sampling time (replay-buffer transform) or inside the model; it also works inside an env.
* :class:`SymLog` - ``sign(x) * log(1 + |x|)`` (thesis eq. 4.21) on chosen keys; :func:`symexp` is its
  inverse.
* :class:`StateGrouping` - the three state-processing variants of thesis §4.6 ("independent",
  "concat", "concat_symlog"), a :class:`~torchrl.envs.transforms.Compose` of TorchRL's
  :class:`~torchrl.envs.transforms.CatTensors` and :class:`SymLog`, chosen from a mode table.

The image transforms override only ``_apply_transform`` (the per-tensor op) plus the per-key spec hook, and
``_reset`` so that the reset observation is transformed too (as TorchRL's own ``ToTensorImage`` and
``Resize`` do). ``forward`` (replay buffers, models) and ``_call`` (env steps) come from
:class:`~torchrl.envs.transforms.Transform`; the image transforms wrap them only to check the input
dtype with the offending key in the message.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.envs.transforms import CatTensors, Compose, ObservationTransform, Transform, UnaryTransform
from torchrl.envs.utils import make_composite_from_td

from peginsert.envs.mdp import STATE_KEYS

__all__ = [
    "ImageDownsample",
    "PixelScale",
    "STATE_GROUPING_MODES",
    "StateGrouping",
    "SymLog",
    "symexp",
    "symlog",
]

_INTERPOLATION_MODES = ("nearest", "nearest-exact", "bilinear", "bicubic", "area")


# --------------------------------------------------------------------------- functional ops
def symlog(x: torch.Tensor) -> torch.Tensor:
    """``sign(x) * log(1 + |x|)`` (thesis eq. 4.21); integer inputs are promoted to float."""
    if not torch.is_floating_point(x):
        x = x.to(torch.get_default_dtype())
    return torch.sign(x) * torch.log1p(torch.abs(x))


def symexp(y: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`symlog`: ``sign(y) * (exp(|y|) - 1)``."""
    if not torch.is_floating_point(y):
        y = y.to(torch.get_default_dtype())
    return torch.sign(y) * torch.expm1(torch.abs(y))


# --------------------------------------------------------------------------- shared plumbing
def _as_key_list(keys: NestedKey | Sequence[NestedKey], what: str) -> list[NestedKey]:
    """Accept one string key or a sequence of keys (TorchRL convention: a nested key such as
    ``("next", "pose")`` goes inside the sequence); reject empty ones."""
    if isinstance(keys, str):
        keys = [keys]
    keys = list(keys)
    if not keys:
        raise ValueError(f"{what} must name at least one key.")
    return keys


class _KeyedObservationTransform(ObservationTransform):
    """Base of our per-key observation transforms.

    Adds to :class:`~torchrl.envs.transforms.ObservationTransform`:
    ``_reset`` that transforms the reset observation (as ToTensorImage/Resize do) and an input check
    ``_check_input(key, tensor)`` run by both ``_call`` (env) and ``forward`` (buffer, model) before the
    inherited per-key loop calls ``_apply_transform``.
    """

    def __init__(self, in_keys: NestedKey | Sequence[NestedKey], out_keys=None):
        in_keys = _as_key_list(in_keys, f"{type(self).__name__}: in_keys")
        out_keys = list(in_keys) if out_keys is None else _as_key_list(out_keys, "out_keys")
        if len(out_keys) != len(in_keys):
            raise ValueError(
                f"{type(self).__name__}: in_keys and out_keys must have the same length, "
                f"got {in_keys} and {out_keys}."
            )
        super().__init__(in_keys=in_keys, out_keys=out_keys)

    def _check_input(self, key: NestedKey, value: torch.Tensor) -> None:  # noqa: B027 - optional hook
        """Raise a clear error if ``value`` (found under ``key``) cannot be transformed."""

    def _check_inputs(self, tensordict: TensorDictBase) -> None:
        for key in self.in_keys:
            value = tensordict.get(key, None)
            if value is not None:
                self._check_input(key, value)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._check_inputs(next_tensordict)
        return super()._call(next_tensordict)

    # auto_batch_size=False: with keyword (tensor) calls, the temporary tensordict gets no batch dims,
    # so shape-changing transforms (HWC -> CHW, resizes) can write their result under the same key.
    @dispatch(source="in_keys", dest="out_keys", auto_batch_size=False)
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._check_inputs(tensordict)
        return super().forward(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # a reset may lack some keys (e.g. the cameras of a state-only run): tolerate them, as TorchRL's
        # image transforms do, through the public switch
        previous = self.missing_tolerance
        self.set_missing_tolerance(True)
        try:
            return self._call(tensordict_reset)
        finally:
            self.set_missing_tolerance(previous)

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        """Each in_key's spec through :meth:`_transform_key_spec`, written at its out_key (nested keys such as
        ``("next", "camera_0")`` included); keys absent from the spec are left alone."""
        if not isinstance(observation_spec, Composite):
            return self._transform_key_spec(observation_spec, self.in_keys[0])
        keys = set(observation_spec.keys(True, True))
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            if in_key in keys:
                observation_spec[out_key] = self._transform_key_spec(observation_spec[in_key].clone(), in_key)
        return observation_spec

    def _transform_key_spec(self, spec: TensorSpec, key: NestedKey) -> TensorSpec:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._extra_repr()}in_keys={self.in_keys}, out_keys={self.out_keys})"

    def _extra_repr(self) -> str:
        return ""


def _check_uint8_image(owner: str, key: NestedKey, dtype: torch.dtype, shape: Sequence[int]) -> None:
    if dtype != torch.uint8:
        raise TypeError(
            f"{owner}: '{key}' must be a uint8 image (..., H, W, C), got dtype {dtype}. "
            f"Apply {owner} to raw camera frames, before any float conversion."
        )
    if len(shape) < 3:
        raise ValueError(
            f"{owner}: '{key}' must have at least 3 dims (..., H, W, C), got shape {tuple(shape)}."
        )


# --------------------------------------------------------------------------- ImageDownsample
class ImageDownsample(_KeyedObservationTransform):
    """Downsample camera frames by an integer factor (block mean), then resize to ``size x size``.

    Thesis §3.1: raw ``H x W`` frames are averaged over ``factor x factor`` blocks
    (``H/factor x W/factor``) and then resized to a square; 512x1024 frames with ``factor=8`` and
    ``size=128`` give 128x128. When ``H`` or ``W`` is not a multiple of ``factor`` the trailing
    rows/columns that do not fill a block are dropped (``avg_pool2d`` semantics). The resize is
    skipped when the pooled frame already is ``size x size``, so the output is then exactly the
    rounded block mean.

    Input and output are uint8, channels-last ``(*batch, H, W, C)`` with any number of leading batch
    dims, so the transform can run inside the env and frames are stored small in the replay buffer.

    Args:
        factor: integer downsampling factor (>= 1; 1 means no pooling).
        size: side of the square output frame (>= 1).
        in_keys: image keys to transform (e.g. ``["camera_0", "camera_1"]``).
        out_keys: where to write the results; defaults to ``in_keys`` (in-place).
        interpolation: ``torch.nn.functional.interpolate`` mode of the square resize
            (``"bilinear"`` by default, with antialiasing when shrinking).
    """

    def __init__(
        self,
        factor: int,
        size: int,
        in_keys: NestedKey | Sequence[NestedKey],
        out_keys: NestedKey | Sequence[NestedKey] | None = None,
        *,
        interpolation: str = "bilinear",
    ):
        for name, value in (("factor", factor), ("size", size)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"ImageDownsample: {name} must be an integer >= 1, got {value!r}.")
        if interpolation not in _INTERPOLATION_MODES:
            raise ValueError(
                f"ImageDownsample: unknown interpolation {interpolation!r}; allowed: {_INTERPOLATION_MODES}."
            )
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.factor = int(factor)
        self.size = int(size)
        self.interpolation = interpolation

    def _pooled_hw(self, key: NestedKey, height: int, width: int) -> tuple[int, int]:
        h, w = height // self.factor, width // self.factor
        if h < 1 or w < 1:
            raise ValueError(
                f"ImageDownsample: '{key}' of size {height}x{width} is smaller than the factor {self.factor}."
            )
        return h, w

    def _check_input(self, key: NestedKey, value: torch.Tensor) -> None:
        _check_uint8_image(type(self).__name__, key, value.dtype, value.shape)
        self._pooled_hw(key, value.shape[-3], value.shape[-2])

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        *batch, height, width, channels = observation.shape
        x = (
            observation.reshape(math.prod(batch), height, width, channels)
            .permute(0, 3, 1, 2)
            .to(torch.float32)
        )
        if self.factor > 1:
            x = F.avg_pool2d(x, kernel_size=self.factor, stride=self.factor)
        if x.shape[-2:] != (self.size, self.size):
            kwargs = {}
            if self.interpolation in ("bilinear", "bicubic"):
                kwargs = {"align_corners": False, "antialias": True}
            x = F.interpolate(x, size=(self.size, self.size), mode=self.interpolation, **kwargs)
        x = x.round_().clamp_(0, 255).to(torch.uint8)
        return x.permute(0, 2, 3, 1).reshape(*batch, self.size, self.size, channels)

    def _transform_key_spec(self, observation_spec: TensorSpec, key: NestedKey) -> TensorSpec:
        shape = observation_spec.shape
        _check_uint8_image(type(self).__name__, key, observation_spec.dtype, shape)
        self._pooled_hw(key, shape[-3], shape[-2])
        return Bounded(
            low=0,
            high=255,
            shape=(*shape[:-3], self.size, self.size, shape[-1]),
            dtype=torch.uint8,
            device=observation_spec.device,
        )

    def _extra_repr(self) -> str:
        return f"factor={self.factor}, size={self.size}, interpolation={self.interpolation!r}, "


# --------------------------------------------------------------------------- PixelScale
class PixelScale(_KeyedObservationTransform):
    """uint8 channels-last frames -> float CHW in ``[-0.5, 0.5]``: ``x / max_value - offset`` with
    ``max_value = 255`` and ``offset = 0.5`` (thesis §3.4).

    Works inside an env (``TransformedEnv``), as a replay-buffer sampling transform (its ``forward``)
    and inside a model (``nn.Sequential``/``TensorDictSequential``); the intended places are the last two
    so that uint8 frames are what is stored. ``max_value`` and ``offset`` are registered buffers (they follow
    ``.to(device)`` and appear in ``state_dict``).

    Args:
        in_keys: image keys (uint8, ``(*batch, H, W, C)``).
        out_keys: where to write ``(*batch, C, H, W)`` results; defaults to ``in_keys``.
        dtype: floating dtype of the output (float32 by default).
    """

    def __init__(
        self,
        in_keys: NestedKey | Sequence[NestedKey],
        out_keys: NestedKey | Sequence[NestedKey] | None = None,
        *,
        dtype: torch.dtype = torch.float32,
    ):
        if not dtype.is_floating_point:
            raise ValueError(f"PixelScale: dtype must be a floating dtype, got {dtype}.")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.dtype = dtype
        self.register_buffer("max_value", torch.tensor(255.0))
        self.register_buffer("offset", torch.tensor(0.5))

    def _check_input(self, key: NestedKey, value: torch.Tensor) -> None:
        _check_uint8_image(type(self).__name__, key, value.dtype, value.shape)

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        x = observation.movedim(-1, -3).to(self.dtype)
        max_value = self.max_value.to(device=x.device, dtype=self.dtype)
        offset = self.offset.to(device=x.device, dtype=self.dtype)
        return x / max_value - offset

    def _transform_key_spec(self, observation_spec: TensorSpec, key: NestedKey) -> TensorSpec:
        shape = observation_spec.shape
        _check_uint8_image(type(self).__name__, key, observation_spec.dtype, shape)
        return Bounded(
            low=-float(self.offset),
            high=1.0 - float(self.offset),
            shape=(*shape[:-3], shape[-1], shape[-3], shape[-2]),
            dtype=self.dtype,
            device=observation_spec.device,
        )

    def _extra_repr(self) -> str:
        return f"dtype={self.dtype}, "


# --------------------------------------------------------------------------- SymLog
class SymLog(UnaryTransform):
    """``y = sign(x) * log(1 + |x|)`` (thesis eq. 4.21) on the chosen keys: TorchRL's ``UnaryTransform`` with
    ``fn=symlog`` and ``inv_fn=symexp``; its specs (Unbounded float, integer inputs promoted) come from
    UnaryTransform's own spec inference.

    Args:
        in_keys: keys to transform (e.g. ``["wrench"]`` or the concatenated ``["state"]``).
        out_keys: where to write the results; defaults to ``in_keys``.
    """

    def __init__(self, in_keys: NestedKey | Sequence[NestedKey], out_keys=None):
        in_keys = _as_key_list(in_keys, "SymLog: in_keys")
        out_keys = list(in_keys) if out_keys is None else _as_key_list(out_keys, "SymLog: out_keys")
        if len(out_keys) != len(in_keys):
            raise ValueError(f"SymLog: in_keys and out_keys must have the same length, got {in_keys} and {out_keys}.")
        super().__init__(in_keys=in_keys, out_keys=out_keys, fn=symlog, inv_fn=symexp)

    def transform_observation_spec(self, observation_spec: TensorSpec, test_output_spec=None) -> TensorSpec:
        # UnaryTransform infers its specs from a pass on zeros that its env-level hook runs first; doing that
        # pass here keeps the one-argument hook of every other transform (and Compose's) working.
        if test_output_spec is None:
            zeros = self.forward(observation_spec.zero())
            test_output_spec = make_composite_from_td(zeros, unsqueeze_null_shapes=False)
        return super().transform_observation_spec(observation_spec, test_output_spec)


# --------------------------------------------------------------------------- StateGrouping
def _independent(in_keys: list[NestedKey], out_key: NestedKey, del_keys: bool) -> list[Transform]:
    return []


def _concat(in_keys: list[NestedKey], out_key: NestedKey, del_keys: bool) -> list[Transform]:
    # sort=False: the concatenation order is the order of in_keys.
    return [CatTensors(in_keys=in_keys, out_key=out_key, del_keys=del_keys, sort=False)]


def _concat_symlog(in_keys: list[NestedKey], out_key: NestedKey, del_keys: bool) -> list[Transform]:
    return [*_concat(in_keys, out_key, del_keys), SymLog(in_keys=[out_key])]


#: thesis §4.6 state-processing variants -> builder of the transforms that implement them.
_STATE_GROUPING_BUILDERS: dict[str, Callable[[list[NestedKey], NestedKey, bool], list[Transform]]] = {
    "independent": _independent,
    "concat": _concat,
    "concat_symlog": _concat_symlog,
}
STATE_GROUPING_MODES: tuple[str, ...] = tuple(_STATE_GROUPING_BUILDERS)


class StateGrouping(Compose):
    """State-modality processing variants of thesis §4.6, as a :class:`~torchrl.envs.transforms.Compose`.

    * ``"independent"``: each modality keeps its own key (an empty Compose, i.e. identity); the model
      gives each one its own encoder.
    * ``"concat"``: :class:`~torchrl.envs.transforms.CatTensors` of ``in_keys`` (in that order) into
      ``out_key``; the originals are removed unless ``del_keys=False``.
    * ``"concat_symlog"``: ``"concat"`` followed by :class:`SymLog` on ``out_key``.

    Being a Compose of stock transforms, it works in an env, a replay buffer and a model, and its specs
    come from CatTensors/SymLog. For replay-buffer use on ``("next", ...)`` entries, build a second
    instance with ``in_keys=[("next", "pose"), ...]`` and ``out_key=("next", "state")``.

    Args:
        mode: one of :data:`STATE_GROUPING_MODES`.
        in_keys: state keys, in concatenation order (default ``("pose", "twist", "wrench")``).
        out_key: key of the concatenated state (default ``"state"``); unused for ``"independent"``.
        del_keys: remove ``in_keys`` after concatenation (default ``True``).
    """

    def __init__(
        self,
        mode: str,
        in_keys: Sequence[NestedKey] = STATE_KEYS,
        out_key: NestedKey = "state",
        *,
        del_keys: bool = True,
    ):
        builder = _STATE_GROUPING_BUILDERS.get(mode) if isinstance(mode, str) else None
        if builder is None:
            raise ValueError(f"StateGrouping: unknown mode {mode!r}; allowed modes: {STATE_GROUPING_MODES}.")
        in_keys = _as_key_list(in_keys, "StateGrouping: in_keys")
        super().__init__(*builder(in_keys, out_key, del_keys))
        self.mode = mode
        self.state_keys = in_keys
        self.out_key = out_key
        self.del_keys = del_keys

    def clone(self) -> StateGrouping:
        # Compose.clone would return a plain Compose; keep the type and the mode.
        return type(self)(self.mode, self.state_keys, self.out_key, del_keys=self.del_keys)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(mode={self.mode!r}, in_keys={self.state_keys}, out_key={self.out_key!r}, "
            f"transforms={list(self.transforms)})"
        )
