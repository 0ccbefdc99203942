"""Tests for peginsert.components.encoders (thesis §3.4 SAC encoders, §4.1.3 MVDeepMDP encoders)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded

from peginsert.components.encoders import (
    CPU_IMAGE_CHANNELS,
    THESIS_IMAGE_CHANNELS,
    ChannelLayerNorm,
    SpatialSoftmax,
    gaussian_head,
    make_multimodal_encoder,
    projection,
    spec_features,
)
from peginsert.components.fusion import ln_silu_mlp
from peginsert.components.mvdeepmdp import MVDeepMDP
from peginsert.components.transforms import PixelScale

IMAGE_KEYS = ("camera_0", "camera_1")
STATE_KEYS = ("pose", "twist", "wrench")


def _obs_spec(size: int = 64, batch: tuple[int, ...] = ()) -> Composite:
    return Composite(
        camera_0=Bounded(0, 255, shape=(*batch, size, size, 3), dtype=torch.uint8),
        camera_1=Bounded(0, 255, shape=(*batch, size, size, 3), dtype=torch.uint8),
        pose=Unbounded(shape=(*batch, 6), dtype=torch.float32),
        twist=Unbounded(shape=(*batch, 6), dtype=torch.float32),
        wrench=Unbounded(shape=(*batch, 6), dtype=torch.float32),
        shape=batch,
    )


def _obs(batch: tuple[int, ...], size: int = 64, uint8: bool = False) -> dict[str, torch.Tensor]:
    if uint8:
        obs = {k: torch.randint(0, 256, (*batch, size, size, 3), dtype=torch.uint8) for k in IMAGE_KEYS}
    else:
        obs = {k: torch.rand(*batch, 3, size, size) - 0.5 for k in IMAGE_KEYS}
    obs.update({k: torch.randn(*batch, 6) for k in STATE_KEYS})
    return obs


def _n(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def _numpy_spatial_softmax(x: np.ndarray, temperature: float) -> np.ndarray:
    """Independent reference: loops over channels, explicit meshgrid of pixel coordinates."""
    n, c, h, w = x.shape
    gx, gy = np.meshgrid(np.linspace(-1.0, 1.0, w), np.linspace(-1.0, 1.0, h))  # gx[i, j] = x_j, gy[i, j] = y_i
    out = np.zeros((n, 2 * c))
    for b in range(n):
        for ch in range(c):
            a = x[b, ch].astype(np.float64) / temperature
            p = np.exp(a - a.max())
            p /= p.sum()
            out[b, 2 * ch] = (p * gx).sum()
            out[b, 2 * ch + 1] = (p * gy).sum()
    return out


# ------------------------------------------------------------------------------------------------
# hand-written layers: SpatialSoftmax, ChannelLayerNorm
# ------------------------------------------------------------------------------------------------


def test_spatial_softmax_one_hot_peak_gives_its_coordinates():
    h, w = 5, 7  # non-square, so swapped x/y axes would fail
    peaks = [(0, 0), (4, 6), (2, 3), (1, 5)]  # (row, col) per channel
    x = torch.zeros(1, len(peaks), h, w)
    for c, (i, j) in enumerate(peaks):
        x[0, c, i, j] = 1e3
    out = SpatialSoftmax(learnable_temperature=False)(x)
    expected = []
    for i, j in peaks:
        expected += [-1 + 2 * j / (w - 1), -1 + 2 * i / (h - 1)]
    torch.testing.assert_close(out[0], torch.tensor(expected), atol=1e-5, rtol=0)


def test_spatial_softmax_uniform_input_is_image_centre_and_size_one_axis_maps_to_zero():
    torch.testing.assert_close(SpatialSoftmax()(torch.zeros(3, 4, 6, 9)), torch.zeros(3, 8), atol=1e-6, rtol=0)
    out = SpatialSoftmax()(torch.randn(2, 3, 1, 5))  # H = 1: every y coordinate is 0
    assert (out[:, 1::2] == 0).all() and out[:, 0::2].abs().max() > 0


def test_spatial_softmax_reset_parameters_restores_its_initial_temperature():
    for learnable in (True, False):
        layer = SpatialSoftmax(temperature=0.3, learnable_temperature=learnable)
        with torch.no_grad():
            layer.log_temperature.fill_(2.0)  # as training moves it
        layer.reset_parameters()
        assert layer.log_temperature.exp().item() == pytest.approx(0.3)


@pytest.mark.parametrize("temperature", [1.0, 0.3])
def test_spatial_softmax_matches_numpy(temperature):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 3, 4, 6, generator=g) * 2
    out = SpatialSoftmax(temperature=temperature, learnable_temperature=False)(x)
    np.testing.assert_allclose(out.numpy(), _numpy_spatial_softmax(x.numpy(), temperature), atol=1e-5)


def test_spatial_softmax_leading_dims_and_temperature_grad():
    ss = SpatialSoftmax(temperature=0.5, learnable_temperature=True)
    x = torch.randn(2, 3, 4, 5, 5)
    out = ss(x)
    assert out.shape == (2, 3, 8)
    torch.testing.assert_close(out.reshape(6, 8), ss(x.reshape(6, 4, 5, 5)))
    out.pow(2).sum().backward()
    assert ss.log_temperature.grad is not None and ss.log_temperature.grad.abs() > 0
    fixed = SpatialSoftmax(learnable_temperature=False)
    assert len(list(fixed.parameters())) == 0 and "log_temperature" in dict(fixed.named_buffers())
    with pytest.raises(ValueError, match="temperature"):
        SpatialSoftmax(temperature=0.0)


def test_channel_layer_norm_normalises_channels_per_pixel():
    torch.manual_seed(0)
    norm = ChannelLayerNorm(4)
    nn.init.normal_(norm.weight)
    nn.init.normal_(norm.bias)
    x = torch.randn(2, 3, 4, 5, 6) * 7 + 3  # leading dims [2, 3], C = 4
    mu = x.mean(dim=-3, keepdim=True)
    var = x.var(dim=-3, unbiased=False, keepdim=True)
    expected = (x - mu) / torch.sqrt(var + 1e-5) * norm.weight[:, None, None] + norm.bias[:, None, None]
    torch.testing.assert_close(norm(x), expected, atol=1e-5, rtol=1e-5)
    assert norm.weight.shape == (4,)  # affine over channels only: any resolution


# ------------------------------------------------------------------------------------------------
# camera / state trunks
# ------------------------------------------------------------------------------------------------


def _camera(channels=CPU_IMAGE_CHANNELS, size=64, **kw):
    enc = make_multimodal_encoder(_obs_spec(size), image_keys=["camera_0"], state_keys=[], image_channels=channels,
                                  **kw)
    return enc.encoders["camera_0"]


def test_camera_trunk_is_conv_layernorm_silu_spatial_softmax_projection():
    cam = _camera(THESIS_IMAGE_CHANNELS)
    convs, proj = cam.trunk
    kinds = [type(m).__name__ for m in convs]
    assert kinds == ["Conv2d", "ChannelLayerNorm", "SiLU"] * 4 + ["SpatialSoftmax"]
    assert [m.out_channels for m in convs if isinstance(m, nn.Conv2d)] == list(THESIS_IMAGE_CHANNELS)
    assert [m.stride for m in convs if isinstance(m, nn.Conv2d)] == [(2, 2), (2, 2), (2, 2), (1, 1)]
    assert all(m.kernel_size == (3, 3) and m.padding == (1, 1) for m in convs if isinstance(m, nn.Conv2d))
    assert [type(m).__name__ for m in proj] == ["Linear", "LayerNorm", "Tanh"]
    # Parameter count of the thesis-size camera encoder (3x3 kernels, RGB input, 128-d projection):
    #   conv 3->32 896 + LN 64, conv 32->64 18496 + LN 128, conv 64->128 73856 + LN 256,
    #   conv 128->256 295168 + LN 512, log-temperature 1, projection Linear 512->128 65664 + LN 256
    assert _n(cam) == 896 + 64 + 18496 + 128 + 73856 + 256 + 295168 + 512 + 1 + 65664 + 256 == 455_297


def test_keypoint_temperature_sets_the_spatial_softmax_and_sharpens_the_keypoints():
    torch.manual_seed(0)
    frames = torch.rand(64, 3, 64, 64) - 0.5
    spread = {}
    for temperature in (1.0, 0.1):
        torch.manual_seed(0)  # same weights: only the temperature differs
        cam = _camera(CPU_IMAGE_CHANNELS, keypoint_temperature=temperature)
        softmax = cam.trunk[0][-1]
        assert softmax.log_temperature.exp().item() == pytest.approx(temperature)
        with torch.no_grad():
            spread[temperature] = cam.trunk[0](frames).std(0).mean().item()  # keypoints' spread over frames
    # softmax(x / T) over the conv map: a lower T concentrates each keypoint's mass, so keypoints move more
    assert spread[0.1] > 3 * spread[1.0]


@pytest.mark.parametrize("size", [64, 128])
@pytest.mark.parametrize("batch", [(), (2,), (2, 3)])
def test_camera_output_shapes_at_any_resolution(size, batch):
    cam = _camera(CPU_IMAGE_CHANNELS, size=64)  # built for 64x64, runs at 128x128 too (spatial softmax)
    out = cam(torch.rand(*batch, 3, size, size) - 0.5)
    assert out.shape == (*batch, 128) and out.abs().max() <= 1.0
    conv_maps = nn.Sequential(*list(cam.trunk[0])[:-1])  # the ConvNet without its spatial softmax
    assert conv_maps(torch.rand(1, 3, size, size)).shape[-2:] == (size // 8, size // 8)  # strides 2,2,2,1


def test_uint8_frames_are_pixel_scaled_inside_the_encoder():
    torch.manual_seed(0)
    cam = _camera((4, 4), strides=2)
    frames = torch.randint(0, 256, (5, 16, 16, 3), dtype=torch.uint8)
    by_hand = frames.permute(0, 3, 1, 2).float() / 255.0 - 0.5  # PixelScale's formula, written out
    torch.testing.assert_close(PixelScale(in_keys=["camera_0"])(camera_0=frames), by_hand)
    torch.testing.assert_close(cam(frames), cam(by_hand), rtol=0, atol=0)


def test_projection_layernorm_tanh_bounded():
    torch.manual_seed(0)
    proj = projection(6, 64)
    x = torch.randn(32, 6) * 1e3  # raw units far from unit scale
    out = proj(x)
    assert out.shape == (32, 64) and out.min() >= -1.0 and out.max() <= 1.0
    pre = proj[1](proj[0](x))  # the LayerNorm'ed pre-activation: zero mean, unit variance per sample
    torch.testing.assert_close(pre.mean(-1), torch.zeros(32), atol=1e-4, rtol=0)
    torch.testing.assert_close(pre.var(-1, unbiased=False), torch.ones(32), atol=1e-3, rtol=0)
    torch.testing.assert_close(out, torch.tanh(pre))


def test_ln_silu_mlp_blocks_with_and_without_head():
    trunk = ln_silu_mlp(6, (32, 16))
    assert [type(m).__name__ for m in trunk] == ["Linear", "LayerNorm", "SiLU"] * 2
    assert [m.normalized_shape for m in trunk if isinstance(m, nn.LayerNorm)] == [(32,), (16,)]
    x = torch.randn(4, 6)
    torch.testing.assert_close(trunk(x), F.silu(trunk[4](trunk[3](F.silu(trunk[1](trunk[0](x)))))))
    headed = ln_silu_mlp(6, (32,), 3)
    assert [type(m).__name__ for m in headed] == ["Linear", "LayerNorm", "SiLU", "Linear"]
    assert headed(x).shape == (4, 3)
    with pytest.raises(ValueError, match="at least one layer"):
        ln_silu_mlp(6, ())


# ------------------------------------------------------------------------------------------------
# the factory, deterministic (SAC)
# ------------------------------------------------------------------------------------------------


def test_factory_reads_shapes_from_composite_spec_and_concatenates_in_key_order():
    torch.manual_seed(0)
    enc = make_multimodal_encoder(_obs_spec(64), image_channels=CPU_IMAGE_CHANNELS)
    assert enc.in_keys == [*IMAGE_KEYS, *STATE_KEYS] and list(enc.encoders) == enc.in_keys
    assert [enc.encoders[k].in_features for k in enc.in_keys] == [3, 3, 6, 6, 6]
    assert [enc.encoders[k].image for k in enc.in_keys] == [True, True, False, False, False]
    assert enc.out_features == 2 * 128 + 3 * 64
    td = TensorDict(_obs((4,), uint8=True), batch_size=[4])
    out = TensorDictModule(enc, in_keys=enc.in_keys, out_keys=["embedding"])(td)["embedding"]
    assert out.shape == (4, 448)
    parts = [enc.encoders[k](td[k]) for k in enc.in_keys]  # each modality on its own
    torch.testing.assert_close(out, torch.cat(parts, -1), rtol=0, atol=0)
    for k in STATE_KEYS:  # a state modality is the projection of its raw value
        torch.testing.assert_close(out[:, 256 + 64 * STATE_KEYS.index(k):][:, :64], enc.encoders[k].trunk(td[k]))
    with pytest.raises(ValueError, match=r"expected 5 inputs in order \['camera_0'"):
        enc(td["camera_0"])


def test_factory_batched_spec_float_chw_spec_grouped_state_and_spec_errors():
    enc = make_multimodal_encoder(_obs_spec(64, batch=(2,)), image_channels=(4, 4), strides=2)
    assert enc.encoders["camera_0"].in_features == 3 and enc.encoders["pose"].in_features == 6
    # After the pixel-scaling transform: float CHW spec, and a grouped 18-d `state`.
    spec = Composite(camera_0=Unbounded(shape=(1, 32, 48)), state=Unbounded(shape=(18,)), shape=())
    assert spec_features(spec, "camera_0", image=True) == 1 and spec_features(_obs_spec(), "camera_0", image=True) == 3
    enc = make_multimodal_encoder(spec, image_keys=["camera_0"], state_keys=["state"], image_channels=(4, 4), strides=2)
    assert enc.in_keys == ["camera_0", "state"] and enc.encoders["state"].in_features == 18
    assert enc(torch.rand(5, 1, 32, 48), torch.randn(5, 18)).shape == (5, 128 + 64)
    with pytest.raises(ValueError, match="'camera_1' not in the observation spec"):
        make_multimodal_encoder(spec, image_keys=["camera_1"], state_keys=[])
    with pytest.raises(ValueError, match=r"'state': expected a spec of rank 3"):
        make_multimodal_encoder(spec, image_keys=["state"], state_keys=[])
    with pytest.raises(ValueError, match="each key once"):
        make_multimodal_encoder(spec, image_keys=["camera_0"], state_keys=["camera_0"])
    with pytest.raises(RuntimeError, match="kernel_sizes"):
        make_multimodal_encoder(spec, image_keys=["camera_0"], state_keys=[], image_channels=(4, 4),
                                kernel_sizes=(3, 3, 3), strides=2)


def test_input_validation_names_key_and_expected_shape():
    enc = make_multimodal_encoder(_obs_spec(16), image_channels=(4, 4), strides=2)
    cam, wrench = enc.encoders["camera_0"], enc.encoders["wrench"]
    with pytest.raises(ValueError, match=r"'camera_0'.*\[\*B, 3, H, W\].*\(2, 4, 16, 16\)"):
        cam(torch.rand(2, 4, 16, 16))  # 4 channels
    with pytest.raises(ValueError, match=r"'camera_0'.*\[\*B, 3, H, W\].*\(2, 16, 16, 3\) torch.float32"):
        cam(torch.rand(2, 16, 16, 3))  # float channels-last: not scaled, not CHW
    with pytest.raises(ValueError, match=r"'camera_0'.*uint8 frame \[\*B, H, W, 3\].*\(2, 3, 16, 16\) torch.uint8"):
        cam(torch.zeros(2, 3, 16, 16, dtype=torch.uint8))  # uint8 channels-first
    with pytest.raises(ValueError, match=r"'camera_0'.*\(16, 16\)"):
        cam(torch.rand(16, 16))
    with pytest.raises(ValueError, match=r"'wrench'.*\[\*B, 6\].*\(4, 7\)"):
        wrench(torch.rand(4, 7))
    with pytest.raises(ValueError, match=r"'wrench'.*\[\*B, 6\].*torch.int64"):
        wrench(torch.zeros(4, 6, dtype=torch.long))
    obs = _obs((3,), size=16)
    obs["pose"] = torch.randn(2, 6)
    with pytest.raises(ValueError, match="disagree on batch dims"):
        enc(*[obs[k] for k in enc.in_keys])


def test_gradients_reach_every_parameter_and_seed_determinism():
    def build_and_run(seed):
        torch.manual_seed(seed)
        enc = make_multimodal_encoder(_obs_spec(32), image_channels=(4, 8, 8, 8))
        obs = _obs((3,), size=32)
        return enc, enc(*[obs[k] for k in enc.in_keys])

    enc, a = build_and_run(0)
    a.pow(2).sum().backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    torch.testing.assert_close(a, build_and_run(0)[1], atol=0, rtol=0)
    assert not torch.allclose(a, build_and_run(1)[1])
    fixed = make_multimodal_encoder(_obs_spec(32), image_channels=(4, 8, 8, 8), learnable_temperature=False)
    assert _n(enc) - _n(fixed) == 2  # one log-temperature per camera


# ------------------------------------------------------------------------------------------------
# the factory, stochastic (MVDeepMDP)
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("min_std", [0.1, 0.01])
def test_gaussian_head_is_softplus_plus_min_std(min_std):
    torch.manual_seed(0)
    head = gaussian_head(8, 5, min_std)
    assert isinstance(head[1], NormalParamExtractor)
    e = torch.randn(4, 8) * 100  # extreme pre-activations
    mean, std = head(e)
    raw = head[0](e)
    torch.testing.assert_close(mean, raw[:, :5], rtol=0, atol=0)
    torch.testing.assert_close(std, F.softplus(raw[:, 5:]) + min_std, rtol=1e-6, atol=1e-6)
    assert (std >= min_std).all()
    with pytest.raises(ValueError, match="min_std"):
        gaussian_head(8, 5, -0.1)


def test_stochastic_encoder_stacks_modalities():
    torch.manual_seed(0)
    enc = make_multimodal_encoder(_obs_spec(32), image_channels=(4, 8, 8, 8), state_hidden=(32, 32), latent_dim=16,
                                  image_out=24, embedding_dim=24)
    assert enc.in_keys == [*IMAGE_KEYS, *STATE_KEYS] and enc.latent_dim == 16
    # state embeddings (32-d) are projected to the common 24 (Linear+LN+tanh), camera trunks already emit 24
    assert [type(m).__name__ for m in enc.embedding_projections["pose"]] == ["Linear", "LayerNorm", "Tanh"]
    assert isinstance(enc.embedding_projections["camera_0"], nn.Identity)
    assert [type(m).__name__ for m in enc.encoders["pose"].trunk] == ["Linear", "LayerNorm", "SiLU"] * 2
    obs = _obs((3,), size=32, uint8=True)
    means, stds, embs = enc(*[obs[k] for k in enc.in_keys])
    assert means.shape == stds.shape == (5, 3, 16) and embs.shape == (5, 3, 24)
    assert (stds >= 0.1).all()
    for m, k in enumerate(enc.in_keys):  # each row is that modality's own encoder (+ its projection)
        mu, sigma, e = enc.encoders[k](obs[k])
        torch.testing.assert_close(means[m], mu, rtol=0, atol=0)
        torch.testing.assert_close(stds[m], sigma, rtol=0, atol=0)
        torch.testing.assert_close(embs[m], enc.embedding_projections[k](e), rtol=0, atol=0)
        assert e.shape == (3, 24 if k in IMAGE_KEYS else 32)
    (means.sum() + stds.sum() + embs.pow(2).sum()).backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    # several leading batch dims
    td = TensorDict(_obs((2, 2), size=32), batch_size=[2, 2])
    means_b, _, embs_b = enc(*[td[k] for k in enc.in_keys])
    assert means_b.shape == (5, 2, 2, 16) and embs_b.shape == (5, 2, 2, 24)


# ------------------------------------------------------------------------------------------------
# the presets on the env's specs: same parameter counts as before the refactor
# ------------------------------------------------------------------------------------------------

# Counted at commit 25db370 (ConvEncoder / StateProjection / StochasticImageEncoder / StochasticStateEncoder +
# GaussianHead), torch.manual_seed(0), on make_env(pixels=True, image_size=64).observation_spec.
PRESET_COUNTS = {
    "sac_cpu": {"encoder": 66_498, "actor": 496_648, "critics": 990_210},
    "sac_state": {"encoder": 1_728, "actor": 365_576, "critics": 728_066},
    "sac": {"encoder": 912_322, "actor": 496_648, "critics": 990_210},
    "mvdeepmdp_cpu": {"encoder": 1_527_426, "model": 10_879_619},
}


@pytest.fixture(scope="module")
def env_specs():
    from peginsert.envs import make_env

    env = make_env(pixels=True, image_size=64)
    try:
        yield env.observation_spec.clone(), env.action_spec.clone()
    finally:
        env.close()


@pytest.mark.parametrize("preset", list(PRESET_COUNTS))
def test_preset_parameter_counts_on_the_env_spec(preset, env_specs):
    obs, act = env_specs
    with initialize_config_dir(config_dir=str(Path(__file__).resolve().parents[1] / "configs"), version_base=None):
        cfg = compose(config_name="train", overrides=[f"pipeline={preset}"])
    if preset.startswith("sac"):
        m = instantiate(cfg.model)(obs, act)
        got = {"encoder": _n(m.encoder), "actor": _n(m.actor), "critics": sum(_n(q) for q in m.qvalue_nets)}
    else:
        n_mod = len(cfg.model.image_keys) + len(cfg.model.state_keys)
        fusion = instantiate(cfg.fusion.module)(latent_dim=cfg.model.latent_dim, embedding_dim=cfg.model.embedding_dim,
                                                num_modalities=n_mod)
        m = instantiate(cfg.model)(obs, act, fusion=fusion)
        assert isinstance(m, MVDeepMDP)
        got = {"encoder": _n(m.encoder), "model": _n(m)}
    assert got == PRESET_COUNTS[preset]
    # CPU presets by hand: camera 16-32-32-32 = (448+32) + (4640+64) + (9248+64) * 2 + 1 + (8320+256) = 32,385;
    # a state projection 6 -> 64 = 448 + 128
    if preset == "sac_cpu":
        assert got["encoder"] == 2 * 32_385 + 3 * 576
