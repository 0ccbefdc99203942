r"""Image augmentations for sampled replay batches (DrQ, SVEA), as TorchRL transforms.

RandomConv (SVEA's random convolution, Hansen, Su & Wang 2021 §5, after Lee et al. 2020): per sample ``i``
and image key, a fresh kernel ``W_i ~ N(0, 1)^{C x C x 3 x 3}`` on the replicate-padded frame::

    x' = round(255 * sigmoid(W_i * (x / 255)))       (same H x W, uint8; SVEA's ``augmentations.random_conv``)

RandomShift (DrQ, Kostrikov, Yarats & Fergus 2020, §3.1): pad each frame by ``p`` pixels, repeating the
border, and crop an ``H x W`` window at a uniformly drawn integer offset, independently per sample::

    x' = crop_{(dy, dx)}(pad_p(x)),    dy, dx ~ U{0, ..., 2p}   <=>   x'[i, j] = x[clip(i + dy - p), clip(j + dx - p)]

DrQ pads 4 pixels at 84 px; here ``pad = 4`` at 64 px and scales with the resolution
(:func:`shift_pad_for`). Frames stay uint8 channels-last, as the replay buffer stores them (the encoder
scales pixels), and the op runs on the sampled batch only, never on stored frames. TorchRL ships
``RandomCrop`` (one offset per call, no padding) but no per-sample padded shift, hence this transform.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec
from torchrl.envs.transforms import ObservationTransform

__all__ = ["RandomConv", "RandomShift", "shift_pad_for"]


def shift_pad_for(image_size: int, *, pad_at_64: int = 4) -> int:
    """DrQ's padding scaled with the frame side: 4 px at 64 px, 8 at 128, at least 1."""
    if image_size < 1:
        raise ValueError(f"image_size must be >= 1, got {image_size}")
    return max(1, round(pad_at_64 * image_size / 64))


class RandomShift(ObservationTransform):
    """Per-sample random integer shift with replicated borders of uint8 ``[*B, H, W, C]`` frames.

    Args:
        pad: the shift range ``p`` (pixels); see :func:`shift_pad_for`.
        in_keys: image keys of the sampled batch, e.g. ``["camera_0", ("next", "camera_0"), ...]``; each key
            (and each sample) gets its own offset, as DrQ augments obs and next obs independently.
        generator: optional ``torch.Generator`` for the offsets (default: torch's global RNG).
    """

    def __init__(self, pad: int, in_keys: Sequence[NestedKey], *, generator: torch.Generator | None = None):
        if isinstance(pad, bool) or int(pad) != pad or pad < 0:
            raise ValueError(f"RandomShift: pad must be an integer >= 0, got {pad!r}")
        in_keys = [in_keys] if isinstance(in_keys, str) else list(in_keys)
        if not in_keys:
            raise ValueError("RandomShift: in_keys must name at least one image key")
        super().__init__(in_keys=in_keys, out_keys=list(in_keys))
        self.pad = int(pad)
        self.generator = generator

    def _apply_transform(self, frames: torch.Tensor) -> torch.Tensor:
        if frames.dtype != torch.uint8 or frames.ndim < 3:
            raise TypeError(f"RandomShift expects uint8 frames [*B, H, W, C], got {frames.dtype} {tuple(frames.shape)}")
        if self.pad == 0:
            return frames
        *batch, h, w, c = frames.shape
        x = frames.reshape(-1, h, w, c)
        n, p = x.shape[0], self.pad
        # replicate-pad H and W (F.pad pads the last dims of an NCHW float view)
        padded = F.pad(x.permute(0, 3, 1, 2).float(), (p, p, p, p), mode="replicate").to(torch.uint8)
        offsets = torch.randint(0, 2 * p + 1, (n, 2), generator=self.generator, device=frames.device)
        rows = (offsets[:, :1] + torch.arange(h, device=frames.device)).view(n, 1, h, 1)
        cols = (offsets[:, 1:] + torch.arange(w, device=frames.device)).view(n, 1, 1, w)
        shifted = padded[torch.arange(n, device=frames.device).view(n, 1, 1, 1),
                         torch.arange(c, device=frames.device).view(1, c, 1, 1), rows, cols]
        return shifted.permute(0, 2, 3, 1).reshape(*batch, h, w, c)

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        return observation_spec  # same shape, dtype and bounds

    def __repr__(self) -> str:
        return f"{type(self).__name__}(pad={self.pad}, in_keys={self.in_keys})"


class RandomConv(ObservationTransform):
    """SVEA's random convolution of uint8 ``[*B, H, W, C]`` frames: one ``N(0, 1)`` 3x3 kernel per sample and
    key (module docstring), replicate padding, sigmoid. A "strong" augmentation: SVEA feeds it to the critic
    only (:class:`~peginsert.components.critic_views.CriticView`), never to the target.

    Args:
        in_keys: image keys to augment (SVEA: the observation's cameras, not the next observation's).
        generator: optional ``torch.Generator`` for the kernels (default: torch's global RNG).
    """

    def __init__(self, in_keys: Sequence[NestedKey], *, generator: torch.Generator | None = None):
        in_keys = [in_keys] if isinstance(in_keys, str) else list(in_keys)
        if not in_keys:
            raise ValueError("RandomConv: in_keys must name at least one image key")
        super().__init__(in_keys=in_keys, out_keys=list(in_keys))
        self.generator = generator

    def _apply_transform(self, frames: torch.Tensor) -> torch.Tensor:
        if frames.dtype != torch.uint8 or frames.ndim < 3:
            raise TypeError(f"RandomConv expects uint8 frames [*B, H, W, C], got {frames.dtype} {tuple(frames.shape)}")
        *batch, h, w, c = frames.shape
        x = frames.reshape(-1, h, w, c).permute(0, 3, 1, 2).float() / 255.0
        n = x.shape[0]
        weights = torch.randn(n * c, c, 3, 3, generator=self.generator, device=frames.device)
        # one grouped convolution: group i is sample i with its own C -> C kernel
        padded = F.pad(x.reshape(1, n * c, h, w), (1, 1, 1, 1), mode="replicate")
        out = torch.sigmoid(F.conv2d(padded, weights, groups=n)) * 255.0
        out = out.round().clamp(0, 255).to(torch.uint8).reshape(n, c, h, w)
        return out.permute(0, 2, 3, 1).reshape(*batch, h, w, c)

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        return observation_spec  # same shape, dtype and bounds

    def __repr__(self) -> str:
        return f"{type(self).__name__}(in_keys={self.in_keys})"
