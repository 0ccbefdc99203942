"""Tests for peginsert.components.fusion against independent computations (thesis eq. 4.2-4.6, 4.15-4.18)."""

import math

import pytest
import torch
from torch.distributions import Independent, kl_divergence

from peginsert.components.fusion import GPoE, MoE, NaiveMean, PoE, UniformMixture

M, E, D = 3, 5, 4
BATCH = (2, 3)


def _inputs(m=M, batch=BATCH, d=D, e=E, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(m, *batch, d, generator=g, dtype=dtype) * 2
    stds = torch.exp(torch.randn(m, *batch, d, generator=g, dtype=dtype) * 0.7)
    emb = torch.randn(m, *batch, e, generator=g, dtype=dtype)
    return means, stds, emb


def _gpoe(dtype=torch.float64, **kw):
    torch.manual_seed(0)
    kw = {"latent_dim": D, "embedding_dim": E, "num_modalities": M, "hidden_dim": 32, **kw}
    return GPoE(**kw).to(dtype)


def _normal_pdf(x, mu, sigma):
    return torch.exp(-0.5 * ((x - mu) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))


def _grid_product(mus, sigmas):
    """Normalised product of 1-D Gaussian pdfs by grid integration: (grid, pdf, mean, var)."""
    x = torch.linspace(-12.0, 12.0, 48001, dtype=torch.float64)
    dens = torch.ones_like(x)
    for mu, s in zip(mus, sigmas):
        dens = dens * _normal_pdf(x, mu, s)
    dens = dens / torch.trapezoid(dens, x)
    mean = torch.trapezoid(x * dens, x)
    var = torch.trapezoid((x - mean) ** 2 * dens, x)
    return x, dens, mean, var


MUS, SIGMAS = [1.5, -0.7, 3.0], [0.8, 1.7, 2.5]


def _fuse_1d(fusion, mus, sigmas):
    means = torch.tensor(mus, dtype=torch.float64).view(-1, 1)  # [M, D=1], empty batch
    stds = torch.tensor(sigmas, dtype=torch.float64).view(-1, 1)
    return fusion(means, stds)


def _check_against_grid(dist, mus, sigmas):
    x, dens, mean, var = _grid_product(mus, sigmas)
    torch.testing.assert_close(dist.mean.squeeze(), mean, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(dist.variance.squeeze(), var, rtol=1e-5, atol=1e-6)
    sel = x[::500]
    pdf = dist.log_prob(sel.unsqueeze(-1)).exp()
    torch.testing.assert_close(pdf, dens[::500], rtol=1e-5, atol=1e-9)


def test_poe_equals_normalised_product_of_densities_1d():
    _check_against_grid(_fuse_1d(PoE(), MUS, SIGMAS), MUS, SIGMAS)


def test_poe_prior_expert_includes_standard_normal():
    dist = _fuse_1d(PoE(prior_expert=True), MUS, SIGMAS)
    _check_against_grid(dist, [*MUS, 0.0], [*SIGMAS, 1.0])
    # and it really differs from the product without the prior
    assert not torch.allclose(dist.mean, _fuse_1d(PoE(), MUS, SIGMAS).mean)


def test_poe_batched_matches_closed_form():
    means, stds, _ = _inputs()
    prec = stds.pow(-2)
    dist = PoE(num_modalities=M, latent_dim=D)(means, stds)
    torch.testing.assert_close(dist.mean, (means * prec).sum(0) / prec.sum(0))
    torch.testing.assert_close(dist.variance, 1 / prec.sum(0))


def test_gpoe_uniform_weights_equal_poe_with_precisions_over_m():
    means, stds, emb = _inputs()
    fusion = _gpoe()
    with torch.no_grad():
        fusion.weight_net[-1].weight.zero_()
        fusion.weight_net[-1].bias.zero_()
    torch.testing.assert_close(fusion.weights(emb), torch.full((M, *BATCH, D), 1 / M, dtype=torch.float64))
    dist = fusion(means, stds, emb)
    prec = stds.pow(-2) / M  # lambda_i T_i with lambda = 1/M
    torch.testing.assert_close(dist.mean, (means * prec).sum(0) / prec.sum(0))
    torch.testing.assert_close(dist.variance, 1 / prec.sum(0))
    # same thing via PoE: precision T/M  <=>  std * sqrt(M)
    ref = PoE()(means, stds * math.sqrt(M))
    torch.testing.assert_close(dist.mean, ref.mean)
    torch.testing.assert_close(dist.stddev, ref.stddev)


@pytest.mark.parametrize("weight_input", ["joint", "per_modality"])
def test_gpoe_matches_eq_4_5_4_6_with_learned_weights(weight_input):
    means, stds, emb = _inputs()
    fusion = _gpoe(weight_input=weight_input)
    lam = fusion.weights(emb).detach()
    assert lam.std() > 1e-3  # non-trivial weights, so this is not the uniform case again
    wprec = lam / stds**2
    dist = fusion(means, stds, emb)
    torch.testing.assert_close(dist.mean, (means * wprec).sum(0) / wprec.sum(0))
    torch.testing.assert_close(dist.variance, 1 / wprec.sum(0))


@pytest.mark.parametrize("weight_input", ["joint", "per_modality"])
def test_gpoe_weights_shape_sum_and_gradient(weight_input):
    means, stds, emb = _inputs(dtype=torch.float32)
    means.requires_grad_(True)
    emb.requires_grad_(True)
    fusion = _gpoe(torch.float32, weight_input=weight_input)
    lam = fusion.weights(emb)
    assert lam.shape == (M, *BATCH, D)
    assert (lam > 0).all()
    torch.testing.assert_close(lam.sum(0), torch.ones(*BATCH, D))
    dist = fusion(means, stds, emb)
    z = dist.rsample()
    assert z.shape == (*BATCH, D)
    ((z - 1.0) ** 2).sum().backward()
    for name, p in fusion.weight_net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    assert emb.grad.abs().sum() > 0  # feature extractors shared with f_gPoE get trained too
    assert means.grad.abs().sum() > 0


def test_gpoe_joint_weights_depend_on_other_modalities_per_modality_do_not():
    _, _, emb = _inputs()
    emb2 = emb.clone()
    emb2[2] += 1.0  # change only modality 2's embedding
    joint, per = _gpoe(weight_input="joint"), _gpoe(weight_input="per_modality")
    # logits of modality 0 (before the softmax) react to e_2 only in the joint net
    assert not torch.allclose(joint.weight_logits(emb)[0], joint.weight_logits(emb2)[0])
    torch.testing.assert_close(per.weight_logits(emb)[0], per.weight_logits(emb2)[0])


def test_gpoe_default_architecture_is_2x1024_layernorm_silu():
    fusion = GPoE(latent_dim=D, embedding_dim=E, num_modalities=M)
    kinds = [type(mod).__name__ for mod in fusion.weight_net]
    assert kinds == ["Linear", "LayerNorm", "SiLU", "Linear", "LayerNorm", "SiLU", "Linear"]
    assert fusion.weight_net[0].in_features == M * E and fusion.weight_net[0].out_features == 1024
    assert fusion.weight_net[3].out_features == 1024 and fusion.weight_net[-1].out_features == M * D


def test_naive_mean_matches_eq_4_16_to_4_18():
    means, stds, _ = _inputs()
    dist = NaiveMean()(means, stds)
    mu = sum(means[i] for i in range(M)) / M
    var = sum(stds[i] ** 2 for i in range(M)) / M
    torch.testing.assert_close(dist.mean, mu)
    torch.testing.assert_close(dist.variance, var)
    z = torch.randn(*BATCH, D, dtype=torch.float64)
    ref = (-0.5 * (z - mu) ** 2 / var - 0.5 * torch.log(2 * math.pi * var)).sum(-1)
    torch.testing.assert_close(dist.log_prob(z), ref)


def test_moe_log_prob_is_log_mean_of_component_pdfs():
    means, stds, _ = _inputs()
    dist = MoE()(means, stds)
    assert isinstance(dist, UniformMixture)
    assert dist.batch_shape == BATCH and dist.event_shape == (D,)
    z = torch.randn(5, *BATCH, D, dtype=torch.float64)
    pdf = torch.zeros(5, *BATCH, dtype=torch.float64)
    for i in range(M):
        pdf = pdf + _normal_pdf(z, means[i], stds[i]).prod(-1) / M
    torch.testing.assert_close(dist.log_prob(z), pdf.log())


def test_moe_stratified_rsample_one_reparameterised_sample_per_expert():
    means, stds, _ = _inputs()
    means.requires_grad_(True)
    dist = MoE()(means, stds)
    assert not dist.has_rsample and not MoE.has_rsample
    with pytest.raises(NotImplementedError):
        dist.rsample()
    z = dist.stratified_rsample()
    assert z.shape == (M, *BATCH, D)
    # sample i is reparameterised through expert i only: d z_i / d mu_j = delta_ij
    (g,) = torch.autograd.grad(z[1].sum(), means)
    expected = torch.zeros_like(means)
    expected[1] = 1.0
    torch.testing.assert_close(g, expected)
    assert dist.stratified_rsample((7,)).shape == (7, M, *BATCH, D)
    # experts in input layout
    torch.testing.assert_close(dist.experts.mean, means)
    assert dist.experts.batch_shape == (M, *BATCH)


@pytest.mark.parametrize("make", [PoE, lambda: PoE(prior_expert=True), NaiveMean, MoE,
                                  lambda: _gpoe(torch.float32)])
def test_stable_for_stds_from_1e_minus4_to_1e2(make):
    fusion = make()
    g = torch.Generator().manual_seed(1)
    # every dim mixes extreme and moderate experts: std in {1e-4, 1e2, log-uniform in between}
    stds = torch.exp(torch.empty(M, *BATCH, D).uniform_(math.log(1e-4), math.log(1e2), generator=g))
    stds[0, ..., 0], stds[1, ..., 0] = 1e-4, 1e2
    stds[:, ..., 1] = 1e-4
    stds[:, ..., 2] = 1e2
    stds.requires_grad_(True)
    means = (torch.randn(M, *BATCH, D, generator=g) * 10).requires_grad_(True)
    emb = torch.randn(M, *BATCH, E, generator=g).requires_grad_(True)
    dist = fusion(means, stds, emb)
    if isinstance(dist, UniformMixture):
        z = dist.stratified_rsample()
        lp = dist.log_prob(z)
    else:
        z = dist.rsample()
        lp = dist.log_prob(z)
        assert torch.isfinite(dist.mean).all() and (dist.stddev > 0).all()
    assert torch.isfinite(z).all() and torch.isfinite(lp).all()
    (z.sum() + lp.sum()).backward()
    params = [means, stds, emb, *fusion.parameters()]
    for p in params:
        if p.grad is not None:
            assert torch.isfinite(p.grad).all()
    assert means.grad.abs().sum() > 0 and stds.grad.abs().sum() > 0


def test_poe_extreme_stds_values_are_right():
    means = torch.tensor([[0.3], [5.0]])
    stds = torch.tensor([[1e-4], [1e2]])
    dist = PoE()(means, stds)
    torch.testing.assert_close(dist.mean, torch.tensor([0.3]), rtol=0, atol=1e-6)
    torch.testing.assert_close(dist.stddev, torch.tensor([1e-4]), rtol=1e-5, atol=0)
    # zero / inf stds are clamped, not NaN
    dist = PoE()(means, torch.tensor([[0.0], [float("inf")]]))
    assert torch.isfinite(dist.mean).all() and torch.isfinite(dist.stddev).all()


@pytest.mark.parametrize("batch", [(), (7,), (2, 3, 4)])
@pytest.mark.parametrize("make", [PoE, NaiveMean, MoE, lambda: _gpoe(torch.float32)])
def test_batch_shapes(make, batch):
    means, stds, emb = _inputs(batch=batch, dtype=torch.float32)
    dist = make()(means, stds, emb)
    assert dist.batch_shape == batch and dist.event_shape == (D,)
    assert dist.log_prob(torch.zeros(*batch, D)).shape == batch
    if not isinstance(dist, UniformMixture):
        assert isinstance(dist, Independent)
        assert dist.rsample().shape == (*batch, D)


def test_gpoe_batch_elements_are_independent():
    # fusing a batch at once equals fusing each element alone (no mixing across batch dims)
    means, stds, emb = _inputs()
    fusion = _gpoe()
    full = fusion(means, stds, emb)
    one = fusion(means[:, 1, 2], stds[:, 1, 2], emb[:, 1, 2])
    torch.testing.assert_close(full.mean[1, 2], one.mean)
    torch.testing.assert_close(full.stddev[1, 2], one.stddev)


def test_kl_between_fusion_outputs_is_full_vector_kl():
    means, stds, emb = _inputs()
    q, p = PoE()(means, stds), NaiveMean()(means, stds)
    kl = kl_divergence(q, p)
    assert kl.shape == BATCH
    mq, vq, mp, vp = q.mean, q.variance, p.mean, p.variance
    ref = 0.5 * (torch.log(vp / vq) + (vq + (mq - mp) ** 2) / vp - 1).sum(-1)
    torch.testing.assert_close(kl, ref)


@pytest.mark.parametrize("make", [PoE, NaiveMean, MoE, lambda: _gpoe(torch.float32)])
def test_invalid_shapes_raise_value_error_naming_shapes(make):
    fusion = make()
    means, stds, emb = _inputs(dtype=torch.float32)
    with pytest.raises(ValueError, match=r"\(3, 2, 3, 4\).*\(3, 3, 4\)"):
        fusion(means, stds[:, 0], emb)
    with pytest.raises(ValueError, match=r"\(3, 3, 5\).*\(3, 2, 3, 4\)"):
        fusion(means, stds, emb[:, 0])  # embeddings batch (3,) vs means batch (2, 3)
    with pytest.raises(ValueError, match=r"\(4,\)"):
        fusion(means[0, 0, 0], stds[0, 0, 0], None)


def test_gpoe_checks_modalities_dims_and_needs_embeddings():
    fusion = _gpoe(torch.float32)
    means, stds, emb = _inputs(dtype=torch.float32)
    with pytest.raises(ValueError, match=r"None"):
        fusion(means, stds)
    with pytest.raises(ValueError, match=r"\(2, 2, 3, 4\)"):
        fusion(means[:2], stds[:2], emb[:2])
    with pytest.raises(ValueError, match=r"\(3, 2, 3, 6\)"):
        fusion(torch.zeros(3, 2, 3, 6), torch.ones(3, 2, 3, 6), emb)
    with pytest.raises(ValueError, match=r"\(3, 2, 3, 2\)"):
        fusion(means, stds, emb[..., :2])
    with pytest.raises(ValueError, match="weight_input"):
        GPoE(latent_dim=D, embedding_dim=E, num_modalities=M, weight_input="concat")


def test_classes_are_hydra_targets_with_a_common_signature():
    hydra_utils = pytest.importorskip("hydra.utils")
    means, stds, emb = _inputs(dtype=torch.float32)
    dims = {"latent_dim": D, "embedding_dim": E, "num_modalities": M}
    for name, extra in [("GPoE", {"hidden_dim": 16}), ("PoE", {"prior_expert": True}), ("MoE", {}),
                        ("NaiveMean", {})]:
        fusion = hydra_utils.instantiate({"_target_": f"peginsert.components.fusion.{name}", **extra}, **dims)
        assert type(fusion).__name__ == name
        dist = fusion(means, stds, emb if fusion.requires_embeddings else None)
        assert dist.batch_shape == BATCH and dist.event_shape == (D,)
