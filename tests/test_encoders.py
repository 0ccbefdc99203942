"""Tests for peginsert.components.encoders (thesis §3.4 SAC encoders, §4.1.3 MVDeepMDP encoders)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, Composite, Unbounded

from peginsert.components.encoders import (
    CPU_IMAGE_CHANNELS,
    THESIS_IMAGE_CHANNELS,
    ConvEncoder,
    GaussianHead,
    MultimodalEncoder,
    MultimodalStochasticEncoder,
    Projection,
    SpatialSoftmax,
    StateProjection,
    StochasticImageEncoder,
    StochasticStateEncoder,
    image_shape_from_spec,
    make_multimodal_encoder,
    make_multimodal_stochastic_encoder,
)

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


def _obs(batch: tuple[int, ...], size: int = 64) -> dict[str, torch.Tensor]:
    obs = {k: torch.rand(*batch, 3, size, size) - 0.5 for k in IMAGE_KEYS}
    obs.update({k: torch.randn(*batch, 6) for k in STATE_KEYS})
    return obs


def _numpy_spatial_softmax(x: np.ndarray, temperature: float) -> np.ndarray:
    """Independent reference: loops over channels, explicit meshgrid of pixel coordinates."""
    n, c, h, w = x.shape
    xs = np.linspace(-1.0, 1.0, w)
    ys = np.linspace(-1.0, 1.0, h)
    gx, gy = np.meshgrid(xs, ys)  # gx[i, j] = xs[j], gy[i, j] = ys[i]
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
# SpatialSoftmax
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


def test_spatial_softmax_uniform_input_is_image_centre():
    out = SpatialSoftmax()(torch.zeros(3, 4, 6, 9))
    torch.testing.assert_close(out, torch.zeros(3, 8), atol=1e-6, rtol=0)


@pytest.mark.parametrize("temperature", [1.0, 0.3])
def test_spatial_softmax_matches_numpy(temperature):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 3, 4, 6, generator=g) * 2
    out = SpatialSoftmax(temperature=temperature, learnable_temperature=False)(x)
    ref = _numpy_spatial_softmax(x.numpy(), temperature)
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-5)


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


# ------------------------------------------------------------------------------------------------
# ConvEncoder / projections
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("size,final", [(64, 8), (128, 16)])
@pytest.mark.parametrize("batch", [(), (2,), (2, 3)])
def test_conv_encoder_output_shapes(size, final, batch):
    enc = ConvEncoder(in_channels=3, channels=CPU_IMAGE_CHANNELS, out_features=128)
    assert enc.feature_map_size(size) == (final, final)  # strides (2,2,2,1), padding k//2
    out = enc(torch.rand(*batch, 3, size, size) - 0.5)
    assert out.shape == (*batch, 128)
    assert out.abs().max() <= 1.0


def test_conv_encoder_thesis_size_shapes_and_parameter_count():
    enc = ConvEncoder(in_channels=3, channels=THESIS_IMAGE_CHANNELS, out_features=128)
    # Parameter count of the thesis-size ConvEncoder (3x3 kernels, RGB input, 128-d projection):
    #   conv  3->32 : 3*32*9+32     =    896   + LN 2*32  =  64
    #   conv 32->64 : 32*64*9+64    =  18496   + LN 2*64  = 128
    #   conv 64->128: 64*128*9+128  =  73856   + LN 2*128 = 256
    #   conv128->256: 128*256*9+256 = 295168   + LN 2*256 = 512
    #   spatial-softmax log-temperature = 1
    #   projection Linear 512->128 = 65664 + LN 2*128 = 256
    #   total = 455,297 per camera (910,594 for the two cameras).
    assert sum(p.numel() for p in enc.parameters()) == 455_297
    assert enc.keypoint_features == 512
    out = enc(torch.rand(2, 3, 64, 64) - 0.5)
    assert out.shape == (2, 128)
    out = enc(torch.rand(1, 3, 128, 128) - 0.5)  # same module, another resolution
    assert out.shape == (1, 128)


def test_conv_encoder_without_projection_returns_keypoints():
    enc = ConvEncoder(in_channels=1, channels=(4, 8), strides=(2, 1), out_features=None)
    out = enc(torch.rand(3, 1, 16, 16))
    assert out.shape == (3, 16) and enc.out_features == 16
    assert out.abs().max() <= 1.0  # expected coordinates lie in the image square [-1, 1]


def test_projection_layernorm_tanh_bounded():
    torch.manual_seed(0)
    proj = StateProjection(in_features=6, out_features=64)
    x = torch.randn(32, 6) * 1e3  # raw units far from unit scale
    out = proj(x)
    assert out.shape == (32, 64)
    assert out.min() >= -1.0 and out.max() <= 1.0
    pre = proj.norm(proj.linear(x))  # the LayerNorm'ed pre-activation: zero mean, unit var per sample
    torch.testing.assert_close(pre.mean(-1), torch.zeros(32), atol=1e-4, rtol=0)
    torch.testing.assert_close(pre.var(-1, unbiased=False), torch.ones(32), atol=1e-3, rtol=0)
    assert isinstance(proj, Projection)


def test_input_validation_names_key_and_shape():
    enc = ConvEncoder(in_channels=3, channels=(4, 4), strides=(2, 2), name="camera_0")
    with pytest.raises(ValueError, match=r"camera_0.*channels.*\(2, 4, 16, 16\)"):
        enc(torch.rand(2, 4, 16, 16))
    with pytest.raises(ValueError, match=r"camera_0.*channels-last"):
        enc(torch.rand(2, 16, 16, 3))
    with pytest.raises(ValueError, match=r"camera_0.*\(16, 16\)"):
        enc(torch.rand(16, 16))
    with pytest.raises(ValueError, match=r"camera_0.*uint8"):
        enc(torch.zeros(2, 3, 16, 16, dtype=torch.uint8))
    sized = ConvEncoder(in_channels=3, image_size=16, channels=(4,), strides=(2,), name="camera_1")
    with pytest.raises(ValueError, match=r"camera_1.*\(16, 16\)"):
        sized(torch.rand(1, 3, 32, 32))
    state = StateProjection(in_features=6, name="wrench")
    with pytest.raises(ValueError, match=r"wrench.*\[\*B, 6\].*\(4, 7\)"):
        state(torch.rand(4, 7))
    with pytest.raises(ValueError, match="kernel_sizes"):
        ConvEncoder(channels=(4, 4), kernel_sizes=(3, 3, 3))


# ------------------------------------------------------------------------------------------------
# MultimodalEncoder + factory
# ------------------------------------------------------------------------------------------------


def test_factory_reads_shapes_from_composite_spec():
    enc = make_multimodal_encoder(_obs_spec(64), image_channels=CPU_IMAGE_CHANNELS)
    assert enc.in_keys == [*IMAGE_KEYS, *STATE_KEYS]
    assert list(enc.encoders.keys()) == enc.in_keys  # deterministic, == input order
    for k in IMAGE_KEYS:
        assert isinstance(enc.encoders[k], ConvEncoder)
        assert enc.encoders[k].in_channels == 3 and enc.encoders[k].name == k
    for k in STATE_KEYS:
        assert enc.encoders[k].in_features == 6
    assert enc.out_features == 2 * 128 + 3 * 64

    td_module = TensorDictModule(enc, in_keys=enc.in_keys, out_keys=["embedding"])
    td = TensorDict(_obs((4,)), batch_size=[4])
    out = td_module(td)["embedding"]
    assert out.shape == (4, 448)
    # forward == concatenation of forward_dict in in_keys order
    parts = enc.forward_dict(td)
    assert list(parts) == enc.in_keys
    torch.testing.assert_close(out, torch.cat([parts[k] for k in enc.in_keys], -1))
    assert enc.as_tensordict_module()(td.clone())["embedding"].shape == (4, 448)
    with pytest.raises(ValueError, match="missing observation keys"):
        enc.forward_dict({"camera_0": td["camera_0"]})
    with pytest.raises(ValueError, match="expects 5 inputs"):
        enc(td["camera_0"])


def test_factory_batched_spec_chw_float_spec_and_grouped_state():
    # Env with batch size [2]: leading spec dims are dropped.
    enc = make_multimodal_encoder(
        _obs_spec(64, batch=(2,)), image_channels=(4, 4), strides=2, check_image_size=True
    )
    assert enc.encoders["camera_0"].image_size == (64, 64)
    assert enc.encoders["pose"].in_features == 6
    # After the pixel-scaling transform: float CHW spec, and a grouped 18-d `state`.
    spec = Composite(
        camera_0=Unbounded(shape=(3, 32, 48), dtype=torch.float32),
        state=Unbounded(shape=(18,), dtype=torch.float32),
        shape=(),
    )
    assert image_shape_from_spec(spec["camera_0"]) == (3, 32, 48)
    assert image_shape_from_spec(_obs_spec(64)["camera_0"]) == (3, 64, 64)
    enc = make_multimodal_encoder(
        spec, image_keys=["camera_0"], state_keys=["state"], image_channels=(4, 4), strides=2
    )
    assert enc.in_keys == ["camera_0", "state"] and enc.encoders["state"].in_features == 18
    assert enc(torch.rand(5, 3, 32, 48), torch.randn(5, 18)).shape == (5, 128 + 64)
    with pytest.raises(ValueError, match="not in the observation spec"):
        make_multimodal_encoder(spec, image_keys=["camera_1"], state_keys=[])


def test_gradients_reach_every_parameter():
    torch.manual_seed(0)
    enc = make_multimodal_encoder(_obs_spec(32), image_channels=(4, 8, 8, 8))
    obs = _obs((3,), size=32)
    enc(*[obs[k] for k in enc.in_keys]).pow(2).sum().backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None, name
        assert p.grad.abs().sum() > 0, name


def test_determinism_with_fixed_seed():
    def build_and_run(seed):
        torch.manual_seed(seed)
        enc = make_multimodal_encoder(_obs_spec(32), image_channels=(4, 8, 8, 8))
        obs = _obs((2,), size=32)
        return enc(*[obs[k] for k in enc.in_keys])

    a, b, c = build_and_run(0), build_and_run(0), build_and_run(1)
    torch.testing.assert_close(a, b, atol=0, rtol=0)
    assert not torch.allclose(a, c)


# ------------------------------------------------------------------------------------------------
# Stochastic encoders (MVDeepMDP)
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("param", ["softplus", "tanh_log_std"])
def test_gaussian_head_std_positive_and_bounded(param):
    head = GaussianHead(
        in_features=8, out_features=5, std_parameterization=param, min_std=0.1, log_std_bounds=(-3.0, 1.0)
    )
    e = torch.randn(4, 8) * 100  # extreme pre-activations
    mean, std = head(e)
    assert mean.shape == std.shape == (4, 5)
    assert (std > 0).all()
    if param == "softplus":
        assert (std >= 0.1).all()
    else:
        assert (std >= np.exp(-3.0) - 1e-6).all() and (std <= np.exp(1.0) + 1e-5).all()
    with pytest.raises(ValueError):
        GaussianHead(in_features=8, std_parameterization="exp")


def test_stochastic_unimodal_encoders():
    img = StochasticImageEncoder(
        in_channels=3, channels=(4, 8), strides=(2, 2), latent_dim=16, embedding_dim=12
    )
    mean, std, emb = img(torch.rand(2, 3, 3, 16, 16) - 0.5)
    assert mean.shape == std.shape == (2, 3, 16) and emb.shape == (2, 3, 12)
    assert (std > 0).all() and emb.abs().max() <= 1.0
    st = StochasticStateEncoder(in_features=6, hidden_sizes=(32, 32), latent_dim=16, name="pose")
    mean, std, emb = st(torch.randn(7, 6))
    assert mean.shape == std.shape == (7, 16) and emb.shape == (7, 32) and (std > 0).all()
    with pytest.raises(ValueError, match="pose"):
        st(torch.randn(7, 5))


def test_multimodal_stochastic_encoder_stacks_modalities():
    torch.manual_seed(0)
    enc = make_multimodal_stochastic_encoder(
        _obs_spec(32), image_channels=(4, 8, 8, 8), state_hidden=(32, 32), latent_dim=16, embedding_dim=24
    )
    assert isinstance(enc, MultimodalStochasticEncoder)
    assert enc.in_keys == [*IMAGE_KEYS, *STATE_KEYS] and enc.num_modalities == 5
    # state embeddings (32-d) are projected to the common 24, image trunks already emit 24
    assert isinstance(enc.embedding_projections["pose"], Projection)
    assert isinstance(enc.embedding_projections["camera_0"], torch.nn.Identity)
    obs = _obs((3,), size=32)
    means, stds, embs = enc(*[obs[k] for k in enc.in_keys])
    assert means.shape == stds.shape == (5, 3, 16)
    assert embs.shape == (5, 3, 24)
    assert (stds > 0).all()
    per = enc.forward_dict(obs)
    for m, k in enumerate(enc.in_keys):
        torch.testing.assert_close(per[k][0], means[m])
        torch.testing.assert_close(per[k][1], stds[m])
        torch.testing.assert_close(per[k][2], embs[m])
    # TensorDict wrapping with several leading batch dims: a TensorDict needs batch dims first, so the
    # wrapped module writes [*B, M, D]; the same numbers as the stacked [M, *B, D] output.
    td = TensorDict(_obs((2, 2), size=32), batch_size=[2, 2])
    out = enc.as_tensordict_module()(td)
    assert out["means"].shape == (2, 2, 5, 16) and out["embeddings"].shape == (2, 2, 5, 24)
    means_b, _, _ = enc(*[td[k] for k in enc.in_keys])
    torch.testing.assert_close(out["means"], means_b.movedim(0, -2))
    # every parameter receives gradient through means, stds and embeddings
    (means.sum() + stds.sum() + embs.pow(2).sum()).backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_multimodal_stochastic_encoder_rejects_mismatched_latents():
    a = StochasticStateEncoder(in_features=6, hidden_sizes=(8,), latent_dim=4)
    b = StochasticStateEncoder(in_features=6, hidden_sizes=(8,), latent_dim=5)
    with pytest.raises(ValueError, match="latent_dim"):
        MultimodalStochasticEncoder(encoders={"pose": a, "twist": b})
    c = StochasticStateEncoder(in_features=6, hidden_sizes=(9,), latent_dim=4)
    with pytest.raises(ValueError, match="embedding_dim"):
        MultimodalStochasticEncoder(encoders={"pose": a, "twist": c}, embedding_dim=None)
    with pytest.raises(ValueError, match="exactly once"):
        MultimodalEncoder(encoders={"pose": StateProjection(in_features=6)}, in_keys=["pose", "pose"])
