"""Tests of peginsert.components.transforms, structured like TorchRL's own transform tests.

Every transform has a ``Test<Name>`` class deriving from :class:`TransformTestBase`. The base class
runs the env-level checks that are the same for every transform (``check_env_specs`` on a single env,
inside a ``SerialEnv``, around a ``SerialEnv``, inside a ``Compose``; rollout values against an
independent numpy reference; rollout data against the transformed specs). Subclasses fill in:

* ``make_transform()`` - the transform under test, configured for :class:`MockInsertionEnv`;
* ``reference(raw)`` - numpy expectation of the transformed entries from untransformed data;
* ``test_transform_no_env``, ``test_transform_compose``, ``test_transform_rb``,
  ``test_transform_model`` - the transform-specific checks (abstract: a subclass that forgets one
  cannot be instantiated, so its tests error out).
"""

from __future__ import annotations

import abc

import numpy as np
import pytest
import torch
from mock_insertion_env import CAMERA_KEYS, STATE_KEYS, MockInsertionEnv
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import (
    Bounded,
    Composite,
    LazyTensorStorage,
    ReplayBuffer,
    TensorDictReplayBuffer,
    Unbounded,
)
from torchrl.envs import CatTensors, Compose, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from peginsert.components.transforms import (
    STATE_GROUPING_MODES,
    ImageDownsample,
    PixelScale,
    StateGrouping,
    SymLog,
    symexp,
    symlog,
)

IMAGE_SHAPE = (16, 32)  # (H, W): the thesis' 1:2 aspect ratio, kept small
MAX_STEPS = 4
ROLLOUT_STEPS = 6  # > MAX_STEPS, so rollouts cross an episode end
SEED = 7
CAMS = list(CAMERA_KEYS)
NEXT_CAMS = [("next", key) for key in CAMS]


# --------------------------------------------------------------------------- numpy references
def np_block_mean(images: np.ndarray, factor: int) -> np.ndarray:
    """Block mean over factor x factor patches of (..., H, W, C), dropping incomplete blocks (float64)."""
    *batch, height, width, channels = images.shape
    h, w = height // factor, width // factor
    x = images[..., : h * factor, : w * factor, :].astype(np.float64)
    x = x.reshape(*batch, h, factor, w, factor, channels)
    return x.mean(axis=(-4, -2))


def np_linear_resize_1d(values: np.ndarray, out_size: int, axis: int) -> np.ndarray:
    """Linear interpolation along ``axis`` with half-pixel centres (align_corners=False)."""
    in_size = values.shape[axis]
    src = (np.arange(out_size) + 0.5) * (in_size / out_size) - 0.5
    src = np.clip(src, 0, None)
    return np.apply_along_axis(lambda v: np.interp(src, np.arange(in_size), v), axis, values)


def np_pixel_scale(images: np.ndarray) -> np.ndarray:
    """uint8 (..., H, W, C) -> float32 (..., C, H, W) in [-0.5, 0.5]."""
    out = images.astype(np.float32) / np.float32(255.0) - np.float32(0.5)
    return np.moveaxis(out, -1, -3)


def np_symlog(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log(1.0 + np.abs(x))


def make_env(**kwargs) -> MockInsertionEnv:
    params = {"image_shape": IMAGE_SHAPE, "max_steps": MAX_STEPS, "seed": SEED, **kwargs}
    return MockInsertionEnv(**params)


def raw_rollout(steps: int = ROLLOUT_STEPS) -> TensorDict:
    """An untransformed rollout (observations depend only on the env seed, not on the actions)."""
    env = make_env()
    torch.manual_seed(0)
    return env.rollout(steps, break_when_any_done=False)


def random_images(*shape: int, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, shape, generator=gen, dtype=torch.uint8)


def assert_matches_spec(env, rollout: TensorDict) -> None:
    """Every observation entry of the rollout (root and next) has the spec's shape/dtype and is in it."""
    steps = rollout.shape[-1]
    for key, spec in env.observation_spec.items(True, True):
        for prefix in ((), ("next",)):
            full_key = (*prefix, *((key,) if isinstance(key, str) else key))
            value = rollout.get(full_key)
            assert value.shape == (steps, *spec.shape), (full_key, value.shape, spec.shape)
            assert value.dtype == spec.dtype, (full_key, value.dtype, spec.dtype)
            assert spec.is_in(value), full_key


# --------------------------------------------------------------------------- shared base
class TransformTestBase(abc.ABC):
    """Shared env-level checks; subclasses provide the transform, its reference and specific tests."""

    atol = 1e-6  # tolerance of rollout values vs the numpy reference

    @abc.abstractmethod
    def make_transform(self):
        """The transform under test, configured for MockInsertionEnv's keys."""

    @abc.abstractmethod
    def reference(self, raw: TensorDict) -> dict:
        """``{key: numpy array}`` expected after the transform, computed from untransformed ``raw``."""

    @abc.abstractmethod
    def test_transform_no_env(self):
        """Called directly on tensordicts (with and without batch dims): values, shapes, dtypes."""

    @abc.abstractmethod
    def test_transform_compose(self):
        """Inside a Compose, outside any env."""

    @abc.abstractmethod
    def test_transform_rb(self):
        """As a sampling transform of a replay buffer."""

    @abc.abstractmethod
    def test_transform_model(self):
        """Inside a model (nn.Sequential with a TensorDictModule)."""

    # ---- shared tests
    def test_single_trans_env_check(self):
        env = TransformedEnv(make_env(), self.make_transform())
        check_env_specs(env, seed=0)

    def test_serial_trans_env_check(self):
        env = SerialEnv(2, lambda: TransformedEnv(make_env(), self.make_transform()))
        try:
            check_env_specs(env, seed=0)
        finally:
            env.close()

    def test_trans_serial_env_check(self):
        env = TransformedEnv(SerialEnv(2, make_env), self.make_transform())
        try:
            check_env_specs(env, seed=0)
        finally:
            env.close()

    def test_compose_env_check(self):
        env = TransformedEnv(make_env(), Compose(self.make_transform()))
        check_env_specs(env, seed=0)

    def test_transform_env(self):
        """Rollout through the transformed env equals the numpy reference; data matches the specs."""
        raw = raw_rollout()
        env = TransformedEnv(make_env(), self.make_transform())
        torch.manual_seed(0)
        rollout = env.rollout(ROLLOUT_STEPS, break_when_any_done=False)
        assert rollout.shape == (ROLLOUT_STEPS,)
        assert_matches_spec(env, rollout)
        for prefix in ((), ("next",)):
            expected = self.reference(raw.get(prefix) if prefix else raw.exclude("next"))
            for key, value in expected.items():
                got = rollout.get((*prefix, key)).numpy()
                np.testing.assert_allclose(got, value, rtol=1e-6, atol=self.atol, err_msg=str((prefix, key)))


# --------------------------------------------------------------------------- ImageDownsample
class TestImageDownsample(TransformTestBase):
    factor, size = 2, 16  # 16x32 -> 8x16 -> 16x16: the square resize only changes H
    atol = 1  # uint8 rounding ties: float32 (torch) vs float64 (numpy)

    def make_transform(self):
        return ImageDownsample(self.factor, self.size, in_keys=CAMS)

    def reference(self, raw):
        return {
            key: np.round(
                np_linear_resize_1d(np_block_mean(raw[key].numpy(), self.factor), self.size, axis=-3)
            )
            for key in CAMS
        }

    def test_transform_env(self):
        super().test_transform_env()
        env = TransformedEnv(make_env(), self.make_transform())
        td = env.reset()
        for key in CAMS:
            assert td[key].shape == (self.size, self.size, 3)
            assert td[key].dtype == torch.uint8

    def test_block_mean_equals_numpy(self):
        images = random_images(2, 3, 32, 48, 3)  # leading batch dims (2, 3)
        t = ImageDownsample(4, 8, in_keys=["img"])  # 32x48 -> 8x12 -> 8x8 (resize W only)
        t_exact = ImageDownsample(4, 8, in_keys=["img"], out_keys=["exact"])
        square = random_images(2, 3, 32, 32, 3, seed=1)  # 32x32 -> 8x8: no resize, exact block mean
        out = t_exact(TensorDict(img=square, batch_size=[2, 3]))
        expected = np.round(np_block_mean(square.numpy(), 4)).astype(np.uint8)
        assert out["exact"].dtype == torch.uint8
        np.testing.assert_array_equal(out["exact"].numpy(), expected)
        np.testing.assert_array_equal(out["img"].numpy(), square.numpy())  # input left untouched
        td = t(TensorDict(img=images, batch_size=[2, 3]))
        assert td["img"].shape == (2, 3, 8, 8, 3) and td["img"].dtype == torch.uint8

    def test_non_multiple_sizes_drop_incomplete_blocks(self):
        images = random_images(35, 37, 3)  # 35x37 with factor 4 -> 8x9 blocks, last rows/cols dropped
        out = ImageDownsample(4, 9, in_keys=["img"], interpolation="nearest")(TensorDict(img=images))
        assert out["img"].shape == (9, 9, 3)
        pooled = np.round(np_block_mean(images.numpy(), 4))
        assert pooled.shape == (8, 9, 3)
        # resizing 8 -> 9 rows with nearest only repeats rows of the block mean
        rows = set(map(bytes, out["img"].numpy().reshape(9, -1)))
        assert rows <= set(map(bytes, pooled.astype(np.uint8).reshape(8, -1)))

    def test_resize_along_height_equals_numpy_linear(self):
        """Thesis case: the downsampled frame is twice as wide as high; only H is resized."""
        gen = np.random.default_rng(0)
        column_profile = gen.integers(0, 256, size=(1, 64, 3)).astype(np.uint8)
        row_profile = gen.integers(0, 256, size=(32, 1, 3)).astype(np.uint8)
        t = ImageDownsample(4, 16, in_keys=["cols", "rows"])  # 32x64 -> 8x16 -> 16x16
        td = TensorDict(
            cols=torch.from_numpy(np.broadcast_to(column_profile, (32, 64, 3)).copy()),
            rows=torch.from_numpy(np.broadcast_to(row_profile, (32, 64, 3)).copy()),
        )
        pooled_cols = np_block_mean(td["cols"].numpy(), 4)  # (8, 16, 3), constant along H
        pooled_rows = np_block_mean(td["rows"].numpy(), 4)  # (8, 16, 3), constant along W
        out = t(td)
        # varying only along W (already 16 wide): every output row equals the rounded block-mean row
        np.testing.assert_array_equal(
            out["cols"].numpy(), np.broadcast_to(np.round(pooled_cols[:1]), (16, 16, 3)).astype(np.uint8)
        )
        # varying only along H: linear (half-pixel) interpolation 8 -> 16 rows, then rounding
        expected_rows = np.round(np_linear_resize_1d(pooled_rows, 16, axis=0))
        diff = np.abs(out["rows"].numpy().astype(np.int64) - expected_rows)
        assert diff.max() <= 1 and (diff == 0).mean() > 0.98  # float32 vs float64 rounding ties only

    def test_thesis_resolution(self):
        frame = random_images(512, 1024, 3)  # raw H x W of the thesis cameras
        t = ImageDownsample(8, 128, in_keys=["camera_0"])
        out = t(TensorDict(camera_0=frame))["camera_0"]
        assert out.shape == (128, 128, 3) and out.dtype == torch.uint8
        env = TransformedEnv(make_env(image_shape=(512, 1024)), ImageDownsample(8, 128, in_keys=CAMS))
        for key in CAMS:
            assert env.observation_spec[key].shape == (128, 128, 3)
            assert env.observation_spec[key].dtype == torch.uint8

    def test_empty_batch(self):
        out = ImageDownsample(2, 8, in_keys=["img"])(
            TensorDict(img=torch.zeros(0, 16, 32, 3, dtype=torch.uint8), batch_size=[0])
        )
        assert out["img"].shape == (0, 8, 8, 3) and out["img"].dtype == torch.uint8

    def test_constant_image_stays_constant(self):
        for mode in ("bilinear", "bicubic", "nearest", "area"):
            img = torch.full((3, 20, 40, 3), 200, dtype=torch.uint8)
            out = ImageDownsample(2, 12, in_keys=["img"], interpolation=mode)(
                TensorDict(img=img, batch_size=[3])
            )
            assert torch.all(out["img"] == 200), mode

    def test_transform_no_env(self):
        t = self.make_transform()
        images = {key: random_images(5, *IMAGE_SHAPE, 3, seed=i) for i, key in enumerate(CAMS)}
        td = t(TensorDict(images, batch_size=[5]))
        for key in CAMS:
            assert td[key].shape == (5, self.size, self.size, 3)
            assert td[key].dtype == torch.uint8
        # unbatched single frame through the dispatch (keyword) interface
        out0, out1 = t(camera_0=images["camera_0"][0], camera_1=images["camera_1"][0])
        np.testing.assert_array_equal(out0.numpy(), td["camera_0"][0].numpy())
        assert out1.shape == (self.size, self.size, 3)

    def test_transform_compose(self):
        images = random_images(4, *IMAGE_SHAPE, 3)
        t = Compose(ImageDownsample(2, 16, in_keys=["camera_0"], out_keys=["small"]))
        td = t(TensorDict(camera_0=images, batch_size=[4]))
        direct = ImageDownsample(2, 16, in_keys=["camera_0"])(
            TensorDict(camera_0=images.clone(), batch_size=[4])
        )
        assert torch.equal(td["small"], direct["camera_0"])
        assert torch.equal(td["camera_0"], images)  # in_key kept when out_keys differ
        spec = TransformedEnv(make_env(), t.clone()).observation_spec
        assert spec["small"].shape == (16, 16, 3) and spec["camera_0"].shape == (*IMAGE_SHAPE, 3)

    def test_transform_rb(self):
        raw = raw_rollout()
        rb = ReplayBuffer(
            storage=LazyTensorStorage(20), transform=ImageDownsample(2, 16, in_keys=CAMS + NEXT_CAMS)
        )
        rb.extend(raw)
        sample = rb.sample(5)
        for key in CAMS + NEXT_CAMS:
            assert sample[key].shape == (5, 16, 16, 3) and sample[key].dtype == torch.uint8
        assert rb.storage[0]["camera_0"].shape == (*IMAGE_SHAPE, 3)  # storage keeps the raw frames

    def test_transform_model(self):
        t = ImageDownsample(2, 16, in_keys=["camera_0"])
        model = nn.Sequential(t, TensorDictModule(nn.Flatten(-3), in_keys=["camera_0"], out_keys=["flat"]))
        td = model(TensorDict(camera_0=random_images(2, 3, *IMAGE_SHAPE, 3), batch_size=[2, 3]))
        assert td["flat"].shape == (2, 3, 16 * 16 * 3) and td["flat"].dtype == torch.uint8

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"factor": 0, "size": 8}, "factor must be an integer >= 1"),
            ({"factor": 1.5, "size": 8}, "factor must be an integer >= 1"),
            ({"factor": 2, "size": 0}, "size must be an integer >= 1"),
            ({"factor": 2, "size": 8, "interpolation": "lanczos"}, "unknown interpolation 'lanczos'"),
            ({"factor": 2, "size": 8, "out_keys": ["a", "b"]}, "same length"),
        ],
    )
    def test_invalid_arguments(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            ImageDownsample(in_keys=["camera_0"], **kwargs)

    def test_invalid_inputs_name_the_key(self):
        t = ImageDownsample(2, 8, in_keys=["camera_0"])
        with pytest.raises(TypeError, match="'camera_0' must be a uint8 image"):
            t(TensorDict(camera_0=torch.zeros(16, 16, 3)))
        with pytest.raises(ValueError, match="'camera_0' of size 1x1 is smaller than the factor 2"):
            t(TensorDict(camera_0=torch.zeros(1, 1, 3, dtype=torch.uint8)))
        env = TransformedEnv(make_env(), Compose(PixelScale(CAMS), ImageDownsample(2, 8, in_keys=CAMS)))
        with pytest.raises(TypeError, match="'camera_0' must be a uint8 image"):
            env.observation_spec  # noqa: B018 - the spec is computed lazily


# --------------------------------------------------------------------------- PixelScale
class TestPixelScale(TransformTestBase):
    def make_transform(self):
        return PixelScale(in_keys=CAMS)

    def reference(self, raw):
        return {key: np_pixel_scale(raw[key].numpy()) for key in CAMS}

    def test_exact_values_and_range(self):
        pixels = torch.arange(256, dtype=torch.uint8).reshape(1, 256, 1).expand(2, 256, 3).contiguous()
        out = PixelScale(in_keys=["img"])(TensorDict(img=pixels))["img"]
        assert out.shape == (3, 2, 256) and out.dtype == torch.float32
        np.testing.assert_array_equal(out.numpy(), np_pixel_scale(pixels.numpy()))
        assert out.min().item() == -0.5 and out.max().item() == 0.5
        assert out[0, 0, 0].item() == -0.5 and out[0, 0, 255].item() == 0.5
        # channel c of the output is channel c of the input
        img = random_images(4, 5, 3)
        out = PixelScale(in_keys=["img"])(TensorDict(img=img))["img"]
        for c in range(3):
            np.testing.assert_array_equal(
                out[c].numpy(), img[..., c].numpy() / np.float32(255) - np.float32(0.5)
            )

    def test_spec_bounds(self):
        env = TransformedEnv(make_env(), self.make_transform())
        for key in CAMS:
            spec = env.observation_spec[key]
            assert spec.shape == (3, *IMAGE_SHAPE) and spec.dtype == torch.float32
            assert torch.all(spec.space.low == -0.5) and torch.all(spec.space.high == 0.5)

    def test_buffers(self):
        t = PixelScale(in_keys=CAMS, dtype=torch.float64)
        assert set(t.state_dict()) == {"max_value", "offset"}
        out = t(TensorDict(camera_0=random_images(2, 2, 3), camera_1=random_images(2, 2, 3)))
        assert out["camera_0"].dtype == torch.float64

    def test_transform_no_env(self):
        t = PixelScale(in_keys=["camera_0"], out_keys=["pixels"])
        images = random_images(2, 3, *IMAGE_SHAPE, 3)
        td = t(TensorDict(camera_0=images, batch_size=[2, 3]))
        assert td["pixels"].shape == (2, 3, 3, *IMAGE_SHAPE)
        np.testing.assert_array_equal(td["pixels"].numpy(), np_pixel_scale(images.numpy()))
        assert td["camera_0"].dtype == torch.uint8  # source kept when out_keys differ

    def test_transform_compose(self):
        t = Compose(ImageDownsample(2, 16, in_keys=CAMS), PixelScale(in_keys=CAMS))
        images = {key: random_images(3, *IMAGE_SHAPE, 3, seed=i) for i, key in enumerate(CAMS)}
        td = t(TensorDict(images, batch_size=[3]))
        small = ImageDownsample(2, 16, in_keys=CAMS)(
            TensorDict({k: v.clone() for k, v in images.items()}, [3])
        )
        for key in CAMS:
            assert td[key].shape == (3, 3, 16, 16)
            np.testing.assert_array_equal(td[key].numpy(), np_pixel_scale(small[key].numpy()))

    def test_transform_rb(self):
        """uint8 frames stored once (ImageDownsample inside the env), scaled only when sampled."""
        env = TransformedEnv(make_env(), ImageDownsample(2, 16, in_keys=CAMS))
        torch.manual_seed(0)
        data = env.rollout(ROLLOUT_STEPS, break_when_any_done=False)
        rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(20), transform=PixelScale(in_keys=CAMS + NEXT_CAMS), batch_size=4
        )
        rb.extend(data)
        stored = rb.storage[0]
        assert stored["camera_0"].dtype == torch.uint8 and stored["camera_0"].shape == (16, 16, 3)
        sample = rb.sample()
        index = sample["index"]
        for key in CAMS + NEXT_CAMS:
            assert sample[key].shape == (4, 3, 16, 16) and sample[key].dtype == torch.float32
            np.testing.assert_array_equal(sample[key].numpy(), np_pixel_scale(data[key][index].numpy()))
            assert sample[key].min() >= -0.5 and sample[key].max() <= 0.5

    def test_transform_model(self):
        encoder = TensorDictModule(nn.Flatten(-3), in_keys=["camera_0"], out_keys=["embedding"])
        model = nn.Sequential(PixelScale(in_keys=["camera_0"]), encoder)
        images = random_images(2, 3, *IMAGE_SHAPE, 3)
        td = model(TensorDict(camera_0=images, batch_size=[2, 3]))
        expected = np_pixel_scale(images.numpy()).reshape(2, 3, -1)
        np.testing.assert_array_equal(td["embedding"].numpy(), expected)
        # tensors in, tensors out (tensordict dispatch), as a first layer of a plain nn.Module
        out = PixelScale(in_keys=["camera_0"])(camera_0=images)
        np.testing.assert_array_equal(out.numpy(), np_pixel_scale(images.numpy()))

    def test_invalid_inputs_name_the_key(self):
        t = PixelScale(in_keys=["camera_1"])
        with pytest.raises(TypeError, match="'camera_1' must be a uint8 image.*float32"):
            t(TensorDict(camera_1=torch.zeros(4, 4, 3)))
        with pytest.raises(ValueError, match="'camera_1' must have at least 3 dims"):
            t(TensorDict(camera_1=torch.zeros(4, 3, dtype=torch.uint8)))
        with pytest.raises(ValueError, match="floating dtype"):
            PixelScale(in_keys=CAMS, dtype=torch.int32)
        env = TransformedEnv(make_env(), Compose(PixelScale(CAMS), PixelScale(CAMS)))
        with pytest.raises(TypeError, match="'camera_0' must be a uint8 image"):
            env.observation_spec  # noqa: B018 - the spec is computed lazily


# --------------------------------------------------------------------------- SymLog
class TestSymLog(TransformTestBase):
    def make_transform(self):
        return SymLog(in_keys=["wrench", "twist"])

    def reference(self, raw):
        return {key: np_symlog(raw[key].numpy().astype(np.float64)) for key in ("wrench", "twist")}

    def test_functions_match_numpy_and_invert(self):
        x = torch.tensor([-1e4, -50.0, -1.0, -1e-3, 0.0, 1e-3, 0.5, 1.0, 50.0, 1e4])
        np.testing.assert_allclose(symlog(x).numpy(), np_symlog(x.numpy().astype(np.float64)), rtol=1e-6)
        np.testing.assert_allclose(symexp(symlog(x)).numpy(), x.numpy(), rtol=1e-5, atol=1e-7)
        assert symlog(torch.tensor(0.0)).item() == 0.0
        assert torch.equal(symlog(-x), -symlog(x))  # odd function
        assert symlog(torch.tensor([3])).dtype == torch.get_default_dtype()  # ints are promoted
        y = torch.linspace(-8, 8, 33, dtype=torch.float64)
        torch.testing.assert_close(symlog(symexp(y)), y)

    def test_spec_hook_with_one_argument(self):
        """As every transform's (and StateGrouping's Compose) hook: spec in, spec out."""
        spec = Composite(wrench=Bounded(-5, 5, shape=(6,)), success=Bounded(0, 1, shape=(1,), dtype=torch.int64))
        out = StateGrouping("concat_symlog", in_keys=["wrench"], out_key="state").transform_observation_spec(spec)
        assert isinstance(out["state"], Unbounded) and out["state"].shape == (6,)
        out = SymLog(in_keys=["success"]).transform_observation_spec(spec.clone())
        assert out["success"].dtype == torch.get_default_dtype()

    def test_spec_unbounded_float(self):
        env = TransformedEnv(
            make_env(), SymLog(in_keys=["wrench", "success"], out_keys=["wrench_log", "s_log"])
        )
        spec = env.observation_spec
        assert type(spec["wrench_log"]).__name__ == "UnboundedContinuous"
        assert spec["wrench_log"].shape == (6,) and spec["wrench_log"].dtype == torch.float32
        assert spec["s_log"].dtype == torch.get_default_dtype()
        assert spec["wrench"].shape == (6,)  # source kept
        check_env_specs(env, seed=0)

    def test_transform_no_env(self):
        x = torch.randn(2, 3, 6, generator=torch.Generator().manual_seed(0)) * 100
        td = SymLog(in_keys=["wrench"], out_keys=["wrench_log"])(TensorDict(wrench=x, batch_size=[2, 3]))
        np.testing.assert_allclose(
            td["wrench_log"].numpy(), np_symlog(x.numpy().astype(np.float64)), rtol=1e-6
        )
        assert torch.equal(td["wrench"], x)
        np.testing.assert_allclose(symexp(td["wrench_log"]).numpy(), x.numpy(), rtol=1e-5)

    def test_transform_compose(self):
        x = torch.randn(4, 6) * 10
        t = Compose(SymLog(in_keys=["wrench"]), SymLog(in_keys=["wrench"]))
        out = t(TensorDict(wrench=x.clone(), batch_size=[4]))["wrench"]
        torch.testing.assert_close(out, symlog(symlog(x)))

    def test_transform_rb(self):
        raw = raw_rollout()
        keys = ["wrench", ("next", "wrench")]
        rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(20), transform=SymLog(in_keys=keys), batch_size=5
        )
        rb.extend(raw)
        sample = rb.sample()
        for key in keys:
            expected = np_symlog(raw[key][sample["index"]].numpy().astype(np.float64))
            np.testing.assert_allclose(sample[key].numpy(), expected, rtol=1e-6)
        torch.testing.assert_close(rb.storage[0]["wrench"], raw["wrench"][0])  # storage stays raw

    def test_transform_model(self):
        linear = nn.Linear(6, 2)
        model = nn.Sequential(
            SymLog(in_keys=["wrench"]), TensorDictModule(linear, in_keys=["wrench"], out_keys=["feat"])
        )
        x = torch.randn(5, 6) * 100
        td = model(TensorDict(wrench=x, batch_size=[5]))
        torch.testing.assert_close(td["feat"], linear(symlog(x)))


# --------------------------------------------------------------------------- StateGrouping
class _StateGroupingTests(TransformTestBase):
    """Shared by the three modes (thesis §4.6); ``mode`` is set by the subclasses."""

    mode: str

    def make_transform(self):
        return StateGrouping(self.mode)

    def reference(self, raw):
        if self.mode == "independent":
            return {key: raw[key].numpy() for key in STATE_KEYS}
        state = np.concatenate([raw[key].numpy() for key in STATE_KEYS], axis=-1)
        return {"state": np_symlog(state.astype(np.float64)) if self.mode == "concat_symlog" else state}

    def expected_keys(self) -> set:
        keys = {*CAMS, "success"}
        return keys | (set(STATE_KEYS) if self.mode == "independent" else {"state"})

    def test_specs_and_keys(self):
        env = TransformedEnv(make_env(), self.make_transform())
        spec = env.observation_spec
        assert set(spec.keys()) == self.expected_keys()
        if self.mode != "independent":
            assert spec["state"].shape == (18,) and spec["state"].dtype == torch.float32
        t = self.make_transform()
        assert isinstance(t, Compose)
        clone = TransformedEnv(make_env(), t).transform.clone()
        assert isinstance(clone, StateGrouping) and clone.mode == self.mode and clone.parent is None

    def test_transform_no_env(self):
        gen = torch.Generator().manual_seed(1)
        data = {key: torch.randn(2, 3, 6, generator=gen) * s for key, s in zip(STATE_KEYS, (0.01, 0.1, 50.0))}
        raw = TensorDict({k: v.clone() for k, v in data.items()}, batch_size=[2, 3])
        td = self.make_transform()(TensorDict(data, batch_size=[2, 3]))
        assert set(td.keys()) == (set(STATE_KEYS) if self.mode == "independent" else {"state"})
        for key, value in self.reference(raw).items():
            np.testing.assert_allclose(td[key].numpy(), value, rtol=1e-6, atol=1e-7)

    def test_transform_compose(self):
        t = Compose(ImageDownsample(2, 16, in_keys=CAMS), self.make_transform())
        env = TransformedEnv(make_env(), t)
        check_env_specs(env, seed=0)
        assert set(env.observation_spec.keys()) == self.expected_keys()
        assert env.observation_spec["camera_0"].shape == (16, 16, 3)

    def test_transform_rb(self):
        raw = raw_rollout()
        root = StateGrouping(self.mode)
        nxt = StateGrouping(self.mode, in_keys=[("next", k) for k in STATE_KEYS], out_key=("next", "state"))
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(20), transform=Compose(root, nxt), batch_size=5)
        rb.extend(raw)
        sample = rb.sample()
        index = sample["index"]
        for prefix in ((), ("next",)):
            sub = raw.get(prefix) if prefix else raw.exclude("next")
            for key, value in self.reference(sub[index]).items():
                np.testing.assert_allclose(sample[(*prefix, key)].numpy(), value, rtol=1e-6, atol=1e-7)

    def test_transform_model(self):
        if self.mode == "independent":  # one input per modality
            encoder = TensorDictModule(
                lambda *xs: torch.cat(xs, -1), in_keys=list(STATE_KEYS), out_keys=["z"]
            )
        else:
            encoder = TensorDictModule(nn.Identity(), in_keys=["state"], out_keys=["z"])
        model = nn.Sequential(self.make_transform(), encoder)
        data = {key: torch.randn(4, 6) * 10 for key in STATE_KEYS}
        td = model(TensorDict({k: v.clone() for k, v in data.items()}, batch_size=[4]))
        cat = torch.cat([data[k] for k in STATE_KEYS], -1)
        torch.testing.assert_close(td["z"], symlog(cat) if self.mode == "concat_symlog" else cat)


class TestStateGroupingIndependent(_StateGroupingTests):
    mode = "independent"

    def test_is_identity(self):
        t = self.make_transform()
        assert len(t.transforms) == 0
        td = TensorDict({key: torch.randn(6) for key in STATE_KEYS})
        out = t(td.clone())
        assert (out == td).all()


class TestStateGroupingConcat(_StateGroupingTests):
    mode = "concat"

    def test_concat_order_follows_in_keys(self):
        """Not sorted (CatTensors' default): the order given is the order in ``state``."""
        td = TensorDict(pose=torch.full((6,), 1.0), twist=torch.full((6,), 2.0), wrench=torch.full((3,), 3.0))
        out = StateGrouping("concat", in_keys=("wrench", "pose", "twist"), out_key="s")(td.clone())
        assert out["s"].tolist() == [3.0] * 3 + [1.0] * 6 + [2.0] * 6
        assert set(out.keys()) == {"s"}

    def test_keep_originals(self):
        env = TransformedEnv(make_env(), StateGrouping("concat", del_keys=False))
        check_env_specs(env, seed=0)
        assert {"pose", "twist", "wrench", "state"} <= set(env.observation_spec.keys())
        td = env.reset()
        torch.testing.assert_close(td["state"], torch.cat([td[k] for k in STATE_KEYS], -1))

    def test_is_cattensors(self):
        (cat,) = StateGrouping("concat").transforms
        assert isinstance(cat, CatTensors) and cat.out_keys == ["state"]


class TestStateGroupingConcatSymlog(_StateGroupingTests):
    mode = "concat_symlog"

    def test_structure(self):
        cat, log = StateGrouping("concat_symlog", out_key="s").transforms
        assert isinstance(cat, CatTensors) and isinstance(log, SymLog) and log.in_keys == ["s"]
        assert type(TransformedEnv(make_env(), self.make_transform()).observation_spec["state"]).__name__ == (
            "UnboundedContinuous"
        )


@pytest.mark.parametrize("mode", ["concatenate", "", None, "Concat"])
def test_state_grouping_unknown_mode(mode):
    with pytest.raises(ValueError, match=rf"unknown mode {mode!r}.*'independent', 'concat', 'concat_symlog'"):
        StateGrouping(mode)
    assert STATE_GROUPING_MODES == ("independent", "concat", "concat_symlog")
