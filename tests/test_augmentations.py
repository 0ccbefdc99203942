"""RandomShift (components/augmentations.py) against DrQ's definition of the shift."""

import itertools

import pytest
import torch
from tensordict import TensorDict

from peginsert.components.augmentations import RandomShift, shift_pad_for


def _reference_shift(frame: torch.Tensor, dy: int, dx: int, pad: int) -> torch.Tensor:
    """x'[i, j] = x[clip(i + dy - p), clip(j + dx - p)] on one [H, W, C] frame (DrQ: replicate pad + crop)."""
    h, w, _ = frame.shape
    rows = (torch.arange(h) + dy - pad).clamp(0, h - 1)
    cols = (torch.arange(w) + dx - pad).clamp(0, w - 1)
    return frame[rows][:, cols]


def _offset_of(out: torch.Tensor, frame: torch.Tensor, pad: int) -> tuple[int, int]:
    hits = [(dy, dx) for dy, dx in itertools.product(range(2 * pad + 1), repeat=2)
            if torch.equal(out, _reference_shift(frame, dy, dx, pad))]
    assert len(hits) == 1, hits
    return hits[0]


def test_each_sample_is_a_replicate_padded_shift_and_every_offset_occurs():
    torch.manual_seed(0)
    pad = 2
    frames = torch.randint(0, 256, (400, 9, 7, 3), dtype=torch.uint8)
    out = RandomShift(pad, ["camera_0"])(TensorDict(camera_0=frames, batch_size=[400]))["camera_0"]
    assert out.shape == frames.shape and out.dtype == torch.uint8
    offsets = [_offset_of(o, f, pad) for o, f in zip(out, frames)]
    counts = torch.bincount(torch.tensor([dy * (2 * pad + 1) + dx for dy, dx in offsets]), minlength=25)
    assert (counts > 0).all() and counts.max() < 3 * 400 / 25  # all 25 offsets, none dominating


def test_keys_are_shifted_independently_and_others_untouched():
    torch.manual_seed(1)
    frames = torch.randint(0, 256, (64, 8, 8, 3), dtype=torch.uint8)
    td = TensorDict({"camera_0": frames.clone(), "pose": torch.ones(64, 6),
                     "next": TensorDict(camera_0=frames.clone(), batch_size=[64])}, batch_size=[64])
    out = RandomShift(3, ["camera_0", ("next", "camera_0")])(td)
    assert not torch.equal(out["camera_0"], out["next", "camera_0"])
    assert torch.equal(out["pose"], torch.ones(64, 6))


def test_zero_pad_is_identity_and_bad_input_is_named():
    frames = torch.randint(0, 256, (2, 5, 5, 3), dtype=torch.uint8)
    assert torch.equal(RandomShift(0, ["c"])(TensorDict(c=frames, batch_size=[2]))["c"], frames)
    with pytest.raises(TypeError, match="uint8"):
        RandomShift(2, ["c"])(TensorDict(c=frames.float(), batch_size=[2]))
    with pytest.raises(ValueError, match="pad"):
        RandomShift(-1, ["c"])


def test_pad_scales_with_resolution():
    assert [shift_pad_for(s) for s in (16, 64, 84, 128)] == [1, 4, 5, 8]
