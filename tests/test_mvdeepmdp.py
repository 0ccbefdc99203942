"""Tests for the MVDeepMDP model and ELBO (peginsert.components.mvdeepmdp / elbo_loss; thesis §4.1, §4.4-4.5)."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from peginsert.components.elbo_loss import MVDeepMDPLoss, make_mvdeepmdp_updater
from peginsert.components.fusion import GPoE
from peginsert.components.mvdeepmdp import (
    MVDeepMDP,
    MVDeepMDPRepresentation,
    diag_gaussian_kl,
    gaussian_nll,
    make_mvdeepmdp,
    read_latent_state,
)
from peginsert.components.offpolicy_update import TransitionRepresentation

IMAGE_KEYS = ("camera_0", "camera_1")
STATE_KEYS = ("pose", "twist", "wrench")
MODS = (*IMAGE_KEYS, *STATE_KEYS)
D, B, S = 16, 8, 16
FUSIONS = ("gpoe", "poe", "moe", "naive")


def _specs(image_keys=IMAGE_KEYS, size=S):
    obs = {k: Unbounded(shape=(6,)) for k in STATE_KEYS}
    obs.update({k: Bounded(low=0, high=255, shape=(size, size, 3), dtype=torch.uint8) for k in image_keys})
    return Composite(obs), Bounded(low=-1.0, high=1.0, shape=(4,))


def _model(fusion="gpoe", joint_transition="fusion", image_keys=IMAGE_KEYS, seed=0) -> MVDeepMDP:
    torch.manual_seed(seed)
    obs, act = _specs(image_keys)
    return make_mvdeepmdp(
        obs,
        act,
        fusion=fusion,
        image_keys=image_keys,
        latent_dim=D,
        embedding_dim=D,
        image_channels=(8, 8),
        fusion_kwargs={"hidden_dim": 32} if fusion == "gpoe" else None,
        encoder_kwargs={"state_hidden": (32, 32), "strides": (2, 1)},
        transition_hidden=(32, 32),
        reward_hidden=(32, 32),
        joint_transition=joint_transition,
        joint_transition_hidden=(32, 32),
    )


def _batch(n=B, image_keys=IMAGE_KEYS, seed=1) -> TensorDict:
    torch.manual_seed(seed)
    obs, act = _specs(image_keys)
    td = TensorDict(dict(obs.rand((n,)).items()), [n])
    td["action"] = act.rand((n,))
    nxt = TensorDict(dict(obs.rand((n,)).items()), [n])
    nxt["reward"] = torch.rand(n, 1) * 11 - 1
    nxt["done"] = torch.zeros(n, 1, dtype=torch.bool)
    nxt["terminated"] = nxt["done"].clone()
    td["next"] = nxt
    return td


def _represent(model, td, next_grad=True):
    """The representation pass the updater runs before the ELBO (obs and next obs, with graph)."""
    return TransitionRepresentation(MVDeepMDPRepresentation(model), next_grad=next_grad)(td.copy())


def _independent_kl(mq, sq, mp, sp):
    """0.5 * sum_d [ log(var_p/var_q) + (var_q + (mu_q - mu_p)^2) / var_p - 1 ] in float64."""
    mq, sq, mp, sp = (t.double() for t in (mq, sq, mp, sp))
    vq, vp = sq**2, sp**2
    return 0.5 * (torch.log(vp / vq) + (vq + (mq - mp) ** 2) / vp - 1).sum(-1)


def _loss_terms(out):
    return {k: v for k, v in out.items() if k.startswith("loss_")}


def _grad_norm(module):
    gs = [p.grad for p in module.parameters() if p.grad is not None]
    return sum(float(g.abs().sum()) for g in gs) if gs else 0.0


# ------------------------------------------------------------------------------------------ closed forms


def test_diag_gaussian_kl_matches_closed_form_and_torch():
    g = torch.Generator().manual_seed(0)
    mq, mp = torch.randn(2, 3, 7, generator=g, dtype=torch.float64).unbind(0)
    sq, sp = torch.exp(torch.randn(2, 3, 7, generator=g, dtype=torch.float64)).unbind(0)
    kl = diag_gaussian_kl(mq, sq, mp, sp)
    assert kl.shape == (3,)
    torch.testing.assert_close(kl, _independent_kl(mq, sq, mp, sp))
    ref = torch.distributions.kl_divergence(
        torch.distributions.Normal(mq, sq), torch.distributions.Normal(mp, sp)
    ).sum(-1)
    torch.testing.assert_close(kl, ref)
    assert torch.allclose(diag_gaussian_kl(mq, sq, mq, sq), torch.zeros(3, dtype=torch.float64))


def test_gaussian_nll_formula():
    r, mu = torch.tensor([1.0, -0.5]), torch.tensor([0.7, 0.1])
    ref = 0.5 * ((r - mu) / 0.2) ** 2 + math.log(0.2) + 0.5 * math.log(2 * math.pi)
    torch.testing.assert_close(gaussian_nll(r, mu, 0.2), ref)
    torch.testing.assert_close(gaussian_nll(r, mu, 0.2), -torch.distributions.Normal(mu, 0.2).log_prob(r))


# ------------------------------------------------------------------------------------------ the loss


def test_shapes_five_modalities():
    model = _model()
    loss = MVDeepMDPLoss(model)
    td = _represent(model, _batch())
    assert model.in_keys == list(MODS) and model.num_modalities == 5
    for prefix in ((), ("next",)):
        assert td.get((*prefix, "view_loc")).shape == (B, 5, D)
        assert td.get((*prefix, "view_scale")).shape == (B, 5, D)
        assert td.get((*prefix, "view_embedding")).shape == (B, 5, D)
        assert td.get((*prefix, "z_views")).shape == (B, 5, D)
        assert td.get((*prefix, "joint_loc")).shape == (B, D)
        assert td.get((*prefix, "z_joint")).shape == (B, D)
    assert td.get("z_joint").requires_grad and td.get(("next", "z_joint")).requires_grad  # full ELBO: both
    out = loss(td)
    assert set(out.keys()) == set(loss.out_keys)
    assert all(v.shape == () for v in out.values())
    s = read_latent_state(td)
    means, stds, hidden = model.predict_views(s.z_views, td["action"])
    assert means.shape == stds.shape == (5, B, D) and hidden.shape == (5, B, 32)
    w = sum(out[f"weight_{m}"] for m in MODS)
    torch.testing.assert_close(w, torch.tensor(1.0))
    torch.testing.assert_close(sum(out[f"transition_weight_{m}"] for m in MODS), torch.tensor(1.0))


def test_terms_equal_independent_computation():
    """KL terms vs closed-form Gaussian KL, reward terms vs the NLL formula (sigma 0.2), beta scaling."""
    model = _model()
    beta = 0.5
    loss = MVDeepMDPLoss(model, beta=beta)
    td = _represent(model, _batch())
    out = loss(td)
    a, r = td["action"], td["next", "reward"]
    s, sn = read_latent_state(td), read_latent_state(td["next"])
    with torch.no_grad():
        pm, ps, ph = model.predict_views(s.z_views, a)
        kl_views = _independent_kl(sn.view_loc, sn.view_scale, pm, ps)  # [M, B]
        joint = model.transition_fusion(pm, ps, ph).base_dist
        kl_joint = _independent_kl(sn.joint_loc, sn.joint_scale, joint.loc, joint.scale)
        c = math.log(0.2) + 0.5 * math.log(2 * math.pi)
        f_views = model.reward_decoder(s.z_views, a)  # [M, B, 1]
        f_joint = model.reward_decoder(s.z_joint, a)
        nll_views = (0.5 * ((r - f_views) / 0.2) ** 2 + c).mean()
        nll_joint = (0.5 * ((r - f_joint) / 0.2) ** 2 + c).mean()
    tol = dict(rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(out["loss_dynamics_views"].double(), beta * kl_views.mean(), **tol)
    torch.testing.assert_close(out["loss_dynamics_joint"].double(), beta * kl_joint.mean(), **tol)
    torch.testing.assert_close(out["kl_joint"].double(), kl_joint.mean(), **tol)
    for i, m in enumerate(MODS):
        torch.testing.assert_close(out[f"kl_{m}"].double(), kl_views[i].mean(), **tol)
    torch.testing.assert_close(out["loss_reward_views"], nll_views, **tol)
    torch.testing.assert_close(out["loss_reward_joint"], nll_joint, **tol)
    # minimisation objective: sum of loss terms = -(J_REW - beta * J_DYN) = -elbo
    total = MVDeepMDPLoss.total(out)
    torch.testing.assert_close(total.detach(), -out["elbo"])
    ref = nll_views + nll_joint + beta * (kl_views.mean() + kl_joint.mean()).float()
    torch.testing.assert_close(total.detach(), ref, **tol)


def test_next_posterior_graph_follows_the_objective():
    """The thesis' ELBO differentiates both KL arguments: the updater's representation keeps the next step's
    graph; the stop-gradient ablation drops it."""
    model = _model()
    _, act = _specs()
    full = make_mvdeepmdp_updater(model, act, hidden=(32, 32)).represent(_batch())
    assert full.get(("next", "view_loc")).requires_grad and full.get("view_loc").requires_grad
    detached = make_mvdeepmdp_updater(model, act, hidden=(32, 32), detach_next_posterior=True).represent(_batch())
    assert not detached.get(("next", "view_loc")).requires_grad and detached.get("view_loc").requires_grad


@pytest.mark.parametrize("fusion", ["gpoe", "moe"])
def test_kl_balance_keeps_the_value_and_splits_the_gradient(fusion):
    """DreamerV2 KL balancing: same loss value as the KL as written; the gradient reaching the next-step
    posterior is (1 - alpha) times, and the one reaching the transition (prior) alpha times, the as-written one."""
    model, alpha = _model(fusion), 0.8
    td = _represent(model, _batch())
    posterior = [td.get(("next", k)) for k in ("view_loc", "view_scale", "joint_loc", "joint_scale")]
    prior = list(model.transition.parameters())
    grads, values = {}, {}
    for balance in (None, alpha):
        out = MVDeepMDPLoss(model, no_reward=True, kl_balance=balance)(td)
        total = MVDeepMDPLoss.total(out)
        values[balance] = total.detach()
        grads[balance] = torch.autograd.grad(total, posterior + prior, retain_graph=True, allow_unused=True)
    torch.testing.assert_close(values[alpha], values[None])
    n = len(posterior)
    checked = 0
    for i, (plain, balanced) in enumerate(zip(grads[None], grads[alpha], strict=True)):
        if plain is None:
            continue
        scale = (1 - alpha) if i < n else alpha
        torch.testing.assert_close(balanced, scale * plain, rtol=1e-4, atol=1e-6)
        checked += int(plain.abs().sum() > 0)
    assert checked > n  # posterior and prior sides both received gradient


def test_kl_balance_rejects_bad_values():
    model = _model()
    with pytest.raises(ValueError, match="kl_balance must be None or in"):
        MVDeepMDPLoss(model, kl_balance=1.5)
    with pytest.raises(ValueError, match="choose one"):
        MVDeepMDPLoss(model, kl_balance=0.8, detach_next_posterior=True)
    with pytest.raises(ValueError, match="Monte-Carlo"):
        MVDeepMDPLoss(_model("moe", joint_transition="feedforward"), kl_balance=0.8)


@pytest.mark.parametrize("balance", [None, 0.95])
def test_detach_next_fusion_weights_cuts_only_the_weight_path(balance):
    """Same loss value. The weight net then gets from the joint KL exactly what it gets when the whole next-step
    posterior is a constant (kl_balance=1: only the prior side through z_t), times the prior side's share;
    the encoders still get more than that (the next-step experts' means and stds are trained)."""
    model = _model("gpoe")
    td = _represent(model, _batch())
    weight_net = list(model.fusion.weight_net.parameters())
    encoders = list(model.encoder.parameters())

    def joint_kl_grads(**kwargs):
        out = MVDeepMDPLoss(model, no_reward=True, **kwargs)(td)
        g = torch.autograd.grad(out["loss_dynamics_joint"], weight_net + encoders, retain_graph=True,
                                allow_unused=True)
        flat = [torch.zeros_like(p) if x is None else x for p, x in zip(weight_net + encoders, g, strict=True)]
        return out["loss_dynamics_joint"].detach(), flat[:len(weight_net)], flat[len(weight_net):]

    value, w_fixed, enc_fixed = joint_kl_grads(kl_balance=balance, detach_next_fusion_weights=True)
    value_plain, w_plain, _ = joint_kl_grads(kl_balance=balance)
    _, w_prior, enc_prior = joint_kl_grads(kl_balance=1.0)
    share = 1.0 if balance is None else balance
    torch.testing.assert_close(value, value_plain)
    for fixed, prior in zip(w_fixed, w_prior, strict=True):
        torch.testing.assert_close(fixed, share * prior, rtol=1e-4, atol=1e-7)
    assert sum((a - share * b).abs().sum() for a, b in zip(w_plain, w_prior, strict=True)) > 1e-6
    assert sum((a - share * b).abs().sum() for a, b in zip(enc_fixed, enc_prior, strict=True)) > 1e-6


def test_detach_next_fusion_weights_is_a_no_op_without_weights_and_rejects_the_stop_gradient():
    model = _model("poe")
    td = _represent(model, _batch())
    plain, held = (MVDeepMDPLoss(model, detach_next_fusion_weights=f)(td) for f in (False, True))
    assert MVDeepMDPLoss(model, detach_next_fusion_weights=True).detach_next_fusion_weights is False
    torch.testing.assert_close(MVDeepMDPLoss.total(held), MVDeepMDPLoss.total(plain))
    with pytest.raises(ValueError, match="choose one"):
        MVDeepMDPLoss(_model("gpoe"), detach_next_fusion_weights=True, detach_next_posterior=True)


def test_loss_reads_the_representation_keys_only():
    model = _model()
    with pytest.raises(KeyError, match="representation"):
        MVDeepMDPLoss(model)(_batch())


def test_gradients_reach_all_representation_parts():
    model = _model("gpoe")
    out = MVDeepMDPLoss(model)(_represent(model, _batch()))
    MVDeepMDPLoss.total(out).backward()
    for key in MODS:
        assert _grad_norm(model.encoder.encoders[key]) > 0, key
        assert _grad_norm(model.transition.transitions[key]) > 0, key
    assert _grad_norm(model.reward_decoder) > 0
    assert _grad_norm(model.fusion.weight_net) > 0
    assert _grad_norm(model.transition_fusion.weight_net) > 0


def test_transition_fusion_has_its_own_weights():
    model = _model("gpoe")
    assert isinstance(model.transition_fusion, GPoE) and model.transition_fusion is not model.fusion
    enc_ids = {id(p) for p in model.fusion.parameters()}
    assert enc_ids and enc_ids.isdisjoint(id(p) for p in model.transition_fusion.parameters())
    assert model.transition_fusion.embedding_dim == model.transition.hidden_dim
    with pytest.raises(ValueError, match="separate instance"):
        MVDeepMDP(encoder=model.encoder, fusion=model.fusion, action_dim=4, transition_fusion=model.fusion)


def test_no_views_drops_view_terms():
    model = _model("gpoe", joint_transition="feedforward")
    loss = MVDeepMDPLoss(model, no_views=True)
    td = _represent(model, _batch())
    out = loss(td)
    assert "loss_reward_views" not in out.keys() and "loss_dynamics_views" not in out.keys()
    assert set(_loss_terms(out)) == {"loss_reward_joint", "loss_dynamics_joint"}
    MVDeepMDPLoss.total(out).backward()
    # the unimodal transitions only serve the view terms here (feed-forward joint transition)
    assert all(p.grad is None for p in model.transition.parameters())
    assert _grad_norm(model.joint_transition) > 0 and _grad_norm(model.fusion.weight_net) > 0
    # eq. 4.19 with the gPoE joint transition: unimodal transitions still feed the joint prior
    model = _model("gpoe")
    out = MVDeepMDPLoss(model, no_views=True)(_represent(model, _batch()))
    assert set(_loss_terms(out)) == {"loss_reward_joint", "loss_dynamics_joint"}
    MVDeepMDPLoss.total(out).backward()
    assert _grad_norm(model.transition) > 0 and _grad_norm(model.transition_fusion) > 0


def test_no_reward_has_no_reward_terms():
    model = _model()
    out = MVDeepMDPLoss(model, no_reward=True)(_represent(model, _batch()))
    assert set(_loss_terms(out)) == {"loss_dynamics_views", "loss_dynamics_joint"}
    MVDeepMDPLoss.total(out).backward()
    assert all(p.grad is None for p in model.reward_decoder.parameters())


def test_no_joint_gpoe_uses_feedforward_transition():
    model = _model("gpoe", joint_transition="feedforward")
    assert model.transition_fusion is None and model.joint_transition is not None
    loss = MVDeepMDPLoss(model)
    assert loss.no_joint_gpoe
    td = _represent(model, _batch())
    out = loss(td)
    s, sn = read_latent_state(td), read_latent_state(td["next"])
    with torch.no_grad():
        mu, sd, _ = model.joint_transition(torch.cat([s.z_joint, td["action"]], -1))
        ref = _independent_kl(sn.joint_loc, sn.joint_scale, mu, sd).mean()
    torch.testing.assert_close(out["loss_dynamics_joint"].double(), ref, rtol=1e-4, atol=1e-4)
    MVDeepMDPLoss.total(out).backward()
    assert _grad_norm(model.joint_transition) > 0
    # the flag must agree with the model
    with pytest.raises(ValueError, match="feedforward"):
        MVDeepMDPLoss(_model("gpoe"), no_joint_gpoe=True)


@pytest.mark.parametrize("fusion", FUSIONS)
def test_all_fusions(fusion):
    model = _model(fusion)
    loss = MVDeepMDPLoss(model)
    td = _represent(model, _batch())
    out = loss(td)
    assert set(out.keys()) == set(loss.out_keys)
    assert all(torch.isfinite(v).all() for v in out.values())
    MVDeepMDPLoss.total(out).backward()
    assert _grad_norm(model.encoder) > 0 and _grad_norm(model.transition) > 0
    assert _grad_norm(model.reward_decoder) > 0
    if fusion == "moe":
        # eq. 4.15: 1/M sum_i ( reward NLL at z_t^i + KL(q_i(next) || p_i) ), no separate view terms
        assert set(_loss_terms(out)) == {"loss_reward_joint", "loss_dynamics_joint"}
        s, sn = read_latent_state(td), read_latent_state(td["next"])
        with torch.no_grad():
            pm, ps, _ = model.predict_views(s.z_views, td["action"])
            kl = _independent_kl(sn.view_loc, sn.view_scale, pm, ps).mean()
            f = model.reward_decoder(s.z_views, td["action"])
            nll = gaussian_nll(td["next", "reward"], f, 0.2).mean()
        torch.testing.assert_close(out["loss_dynamics_joint"].double(), kl, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(out["loss_reward_joint"], nll, rtol=1e-4, atol=1e-4)
    else:
        assert set(_loss_terms(out)) == {
            "loss_reward_views",
            "loss_reward_joint",
            "loss_dynamics_views",
            "loss_dynamics_joint",
        }


@pytest.mark.parametrize("fusion", ("gpoe", "moe"))
def test_feedforward_variant_runs_for(fusion):
    model = _model(fusion, joint_transition="feedforward")
    out = MVDeepMDPLoss(model)(_represent(model, _batch()))
    assert all(torch.isfinite(v).all() for v in out.values())


@pytest.mark.parametrize("enc_std,trans_std", [(1e-4, 1e-4), (1e2, 1e2), (1e-4, 1e2), (1e2, 1e-4)])
@pytest.mark.parametrize("fusion", ("gpoe", "moe"))
def test_finite_for_extreme_stds(fusion, enc_std, trans_std):
    model = _model(fusion)
    encoder_heads = {id(m) for m in model.encoder.modules() if isinstance(m, NormalParamExtractor)}

    def force(value):
        def hook(module, args, output):
            mean, std = output
            return mean, torch.full_like(std, value) + 0 * std

        return hook

    for m in model.modules():
        if isinstance(m, NormalParamExtractor):
            m.register_forward_hook(force(enc_std if id(m) in encoder_heads else trans_std))
    out = MVDeepMDPLoss(model)(_represent(model, _batch()))
    assert all(torch.isfinite(v).all() for v in out.values()), {k: float(v) for k, v in out.items()}
    MVDeepMDPLoss.total(out).backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_optimisation_on_linear_system_reduces_loss():
    """z-dynamics from a linear system s' = A s + B a, reward = -|s|; state modalities only."""
    torch.manual_seed(0)
    obs, act = _specs(image_keys=())
    model = make_mvdeepmdp(
        obs,
        act,
        fusion="gpoe",
        image_keys=(),
        latent_dim=8,
        embedding_dim=16,
        fusion_kwargs={"hidden_dim": 32},
        encoder_kwargs={"state_hidden": (32, 32)},
        transition_hidden=(32, 32),
        reward_hidden=(32, 32),
    )
    n = 256
    g = torch.Generator().manual_seed(0)
    A = 0.9 * torch.linalg.qr(torch.randn(4, 4, generator=g))[0]
    Bm = 0.3 * torch.randn(4, 4, generator=g)
    mix = {k: torch.randn(4, 6, generator=g) for k in STATE_KEYS}
    s = torch.randn(n, 4, generator=g)
    a = torch.rand(n, 4, generator=g) * 2 - 1
    s2 = s @ A.T + a @ Bm.T
    views = lambda x: {k: x @ mix[k] + 0.01 * torch.randn(n, 6, generator=g) for k in STATE_KEYS}  # noqa: E731
    data = TensorDict(
        {
            **views(s),
            "action": a,
            "next": TensorDict({**views(s2), "reward": -s.norm(dim=-1, keepdim=True)}, [n]),
        },
        [n],
    )
    loss = MVDeepMDPLoss(model)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=0.01)

    def evaluate():
        torch.manual_seed(123)
        with torch.no_grad():
            return float(MVDeepMDPLoss.total(loss(_represent(model, data))))

    before = evaluate()
    for _step in range(60):
        idx = torch.randint(n, (64,), generator=g)
        out = loss(_represent(model, data[idx]))
        opt.zero_grad()
        MVDeepMDPLoss.total(out).backward()
        opt.step()
    after = evaluate()
    assert after < 0.5 * before, (before, after)


# ------------------------------------------------------------------------------------------ updater / policy


def test_updater_runs_sac_on_z_joint_and_writes_priorities():
    model = _model("gpoe")
    _, act = _specs()
    up = make_mvdeepmdp_updater(model, act, hidden=(32, 32), z_key="embedding")
    opt = up.optimizers["representation"]
    assert isinstance(opt, torch.optim.AdamW)
    assert opt.defaults["lr"] == 3e-4 and opt.defaults["weight_decay"] == 0.01
    assert {id(p) for p in model.parameters()} == {id(p) for g in opt.param_groups for p in g["params"]}
    assert up.sac_modules.feature_keys == ["embedding"]
    before = [p.detach().clone() for p in model.encoder.parameters()]
    for i in range(2):
        batch = _batch(seed=10 + i)
        stats = up.update(batch)
        assert batch.get("td_error").shape == (B,)
    assert (
        stats["actor_updated"] and math.isfinite(stats["loss_actor"]) and math.isfinite(stats["loss_qvalue"])
    )
    assert any(not torch.equal(b, p) for b, p in zip(before, model.encoder.parameters()))
    td = up.policy(_batch().exclude("next"))
    assert td["action"].shape == (B, 4) and "embedding" not in td.keys()


def test_policy_module_mean_at_eval():
    model = _model("gpoe")
    pm = model.policy_module()
    obs = _batch().exclude("next")
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        z1 = pm(obs.clone())["z_joint"]
        z2 = pm(obs.clone())["z_joint"]
        ref = model.encode(obs, sample=False).joint_loc
    torch.testing.assert_close(z1, z2)
    torch.testing.assert_close(z1, ref)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        z3 = pm(obs.clone())["z_joint"]
    assert not torch.allclose(z1, z3)


@pytest.mark.parametrize("fusion", ["gpoe", "moe"])
def test_sac_reads_the_fused_mean_when_sample_latent_is_off(fusion):
    """sample_latent=False: critic, actor and the collection policy read joint_loc, the fused posterior's mean,
    in both exploration modes; the ELBO still gets its sample z_joint."""
    model = _model(fusion)
    _, act = _specs()
    up = make_mvdeepmdp_updater(model, act, hidden=(32, 32), sample_latent=False)
    assert up.sac_modules.feature_keys == ["joint_loc"]
    assert all(q.in_keys == ["joint_loc", "action"] for q in up.sac_modules.qvalue_nets)
    assert up.sac_modules.actor.in_keys == ["joint_loc"]
    latent = up.policy.module[0]  # the collection policy's obs -> latent step
    assert latent.out_keys == ["joint_loc"]
    obs = _batch().exclude("next")
    with torch.no_grad():
        mean = model.encode(obs, sample=False).joint_loc
        for mode in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
            with set_exploration_type(mode):
                td = latent(obs.clone())
            torch.testing.assert_close(td["joint_loc"], mean)
            assert "z_joint" not in td.keys()
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            action = up.policy(obs.clone())["action"]
            expected = up.sac_modules.actor(TensorDict({"joint_loc": mean}, [B]))["action"]
        torch.testing.assert_close(action, expected)
    batch = up.represent(_batch())
    assert not torch.allclose(batch["z_joint"], batch["joint_loc"])  # the ELBO's input is still a sample
    for i in range(2):
        stats = up.update(_batch(seed=30 + i))
    assert math.isfinite(stats["loss_qvalue"]) and math.isfinite(stats["loss_dynamics_joint"])


def test_updater_options_moe_full_elbo_no_critic_grad():
    model = _model("moe")
    _, act = _specs()
    up = make_mvdeepmdp_updater(
        model, act, hidden=(32, 32), detach_next_posterior=False, critic_trains_representation=False
    )
    assert up.represent(_batch()).get(("next", "view_loc")).requires_grad
    for i in range(2):
        stats = up.update(_batch(seed=20 + i))
    assert math.isfinite(stats["loss_dynamics_joint"]) and math.isfinite(stats["loss_actor"])
