"""DeepMDP and DBC (components/deepmdp.py, components/dbc.py): their losses against the papers' equations
computed independently on a small batch, where their gradients go, and their place in Algorithm 7's order."""

from __future__ import annotations

import pytest
import test_sac
import torch
from test_offpolicy_update import _record_steps

from peginsert.components.dbc import bisimulation_loss, bisimulation_loss_code_form, make_dbc_updater
from peginsert.components.deepmdp import make_deepmdp_updater
from peginsert.components.encoders import ProjectedEncoder
from peginsert.components.sac import make_sac_modules

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater:UserWarning")

SMALL = test_sac.SMALL
env, batch_data = test_sac.env, test_sac.batch_data  # fixtures: the mock env, 8 transitions of 16x16 frames
LATENT = 6


def _modules(env, latent_dim=LATENT):
    torch.manual_seed(0)
    return make_sac_modules(env.observation_spec, env.action_spec, latent_dim=latent_dim, **SMALL)


def _grad_norm(params):
    return sum(float(p.grad.abs().sum()) for p in params if p.grad is not None)


# ------------------------------------------------------------------------------------------ the latent


def test_latent_is_the_projection_of_the_concatenated_embeddings(env, batch_data):
    modules = _modules(env)
    net = modules.encoder.module
    assert isinstance(net, ProjectedEncoder) and net.out_features == LATENT
    td = modules.encoder(batch_data.clone())
    with torch.no_grad():
        e = net.encoder(*[batch_data[k] for k in net.in_keys])
        lin, norm = net.projection[0], net.projection[1]
        expected = torch.tanh(norm(lin(e)))
    torch.testing.assert_close(td["embedding"], expected)
    assert td["embedding"].shape == (batch_data.shape[0], LATENT) and td["embedding"].abs().max() <= 1
    with pytest.raises(ValueError, match="latent_dim"):
        make_deepmdp_updater(make_sac_modules(env.observation_spec, env.action_spec, **SMALL))


# ------------------------------------------------------------------------------------------ DeepMDP


def test_deepmdp_loss_is_the_papers_equation(env, batch_data):
    modules = _modules(env)
    up = make_deepmdp_updater(modules, hidden=(16,))
    loss = up.objectives[0].loss
    td = up.represent(batch_data.clone())
    out = loss(td)
    z, z_next, a, r = td["embedding"], td["next", "embedding"], td["action"], td["next", "reward"]
    with torch.no_grad():
        za = torch.cat([z, a], -1)
        reward_hat = loss.reward.out(loss.reward.mlp(za))
        next_hat = loss.transition.out(loss.transition.mlp(za))
        l_r = sum(abs(float(r[i, 0] - reward_hat[i, 0])) for i in range(len(r))) / len(r)
        l_p = sum(float(((z_next[i] - next_hat[i]) ** 2).sum().sqrt()) for i in range(len(r))) / len(r)
    assert out["loss_reward"].item() == pytest.approx(l_r, rel=1e-5)
    assert out["loss_transition"].item() == pytest.approx(l_p, rel=1e-5)
    assert set(out.keys()) == set(loss.out_keys)


def test_deepmdp_gradient_reaches_the_encoder_through_both_latents(env, batch_data):
    modules = _modules(env)
    up = make_deepmdp_updater(modules, hidden=(16,))
    assert up.representation.next_grad  # the objective declares it: phi(s') is learned too
    loss, enc = up.objectives[0].loss, list(modules.encoder.parameters())
    td = up.represent(batch_data.clone())
    td.set("embedding", td["embedding"].detach())  # only phi(s') keeps its graph
    loss(td)["loss_transition"].backward()
    assert _grad_norm(enc) > 0


def test_deepmdp_detached_next_latent_keeps_the_value_and_cuts_only_that_path(env, batch_data):
    def transition_grad(detach_option, detach_by_hand=False):
        modules = _modules(env)
        up = make_deepmdp_updater(modules, hidden=(16,), detach_next_latent=detach_option)
        assert up.representation.next_grad is (not detach_option)
        td = up.represent(batch_data.clone())
        assert td["next", "embedding"].requires_grad is (not detach_option)
        if detach_by_hand:
            td.set(("next", "embedding"), td["next", "embedding"].detach())
        out = up.objectives[0].loss(td)["loss_transition"]
        out.backward()
        return out.detach(), [torch.zeros_like(p) if p.grad is None else p.grad for p in modules.encoder.parameters()]

    value, grad = transition_grad(True)
    full_value, full_grad = transition_grad(False)
    hand_value, hand_grad = transition_grad(False, detach_by_hand=True)
    torch.testing.assert_close(value, full_value)  # same value: only the gradient differs
    torch.testing.assert_close(value, hand_value)
    for g, h in zip(grad, hand_grad, strict=True):  # the phi(s) path alone, as an explicit detach gives
        torch.testing.assert_close(g, h)
    assert any(not torch.allclose(g, f) for g, f in zip(grad, full_grad, strict=True))
    assert sum(float(g.abs().sum()) for g in grad) > 0


def test_deepmdp_owns_the_encoder_and_steps_after_the_critic(env, batch_data):
    modules = _modules(env)
    up = make_deepmdp_updater(modules, hidden=(16,))
    sac, loss = up.loss, up.objectives[0].loss
    groups = {"critic": list(sac.qvalue_network_params.values(True, True)), "encoder": list(modules.encoder.parameters()),
              "models": list(loss.parameters()), "actor": list(sac.actor_network_params.values(True, True))}
    log = _record_steps(up, groups)
    up.update(batch_data.clone())
    up.update(batch_data.clone())
    assert log[:3] == [("critic", ["critic"]), ("deepmdp", ["encoder", "models"]), ("target", [])]
    assert [name for name, _ in log[3:]] == ["critic", "deepmdp", "actor", "alpha", "target"]


def test_deepmdp_loss_alone_fits_a_batch(env, batch_data):
    modules = _modules(env)
    up = make_deepmdp_updater(modules, hidden=(32,), representation_lr=3e-3)
    objective = up.objectives[0]
    first = None
    for _ in range(60):
        out = objective.loss(up.represent(batch_data.clone()))
        total = out["loss_reward"] + out["loss_transition"]
        first = float(total.detach()) if first is None else first
        objective.optimizer.zero_grad()
        total.backward()
        objective.optimizer.step()
    assert float(total.detach()) < 0.5 * first


# ------------------------------------------------------------------------------------------ DBC


def test_bisimulation_loss_is_eq_4_pair_by_pair():
    torch.manual_seed(0)
    b, d = 5, 3
    z, mu, sigma = torch.randn(b, d), torch.randn(b, d), torch.rand(b, d) + 0.1
    r, perm = torch.randn(b, 1), torch.tensor([3, 0, 4, 1, 2])
    terms = []
    for i in range(b):
        j = int(perm[i])
        l1 = sum(abs(float(z[i, k] - z[j, k])) for k in range(d))
        w2 = (sum(float(mu[i, k] - mu[j, k]) ** 2 + float(sigma[i, k] - sigma[j, k]) ** 2 for k in range(d))) ** 0.5
        terms.append((l1 - abs(float(r[i, 0] - r[j, 0])) - 0.9 * w2) ** 2)
    assert float(bisimulation_loss(z, r, mu, sigma, perm, 0.9)) == pytest.approx(sum(terms) / b, rel=1e-5)


def test_bisimulation_code_form_is_dbcs_update_encoder_dimension_by_dimension():
    torch.manual_seed(0)
    b, d = 5, 3
    z, mu, sigma = 2 * torch.randn(b, d), torch.randn(b, d), torch.rand(b, d) + 0.1
    r, perm = torch.randn(b, 1), torch.tensor([3, 0, 4, 1, 2])

    def huber(x):
        return 0.5 * x * x if abs(x) < 1 else abs(x) - 0.5

    terms = []
    for i in range(b):
        j = int(perm[i])
        for k in range(d):
            w2 = (float(mu[i, k] - mu[j, k]) ** 2 + float(sigma[i, k] - sigma[j, k]) ** 2) ** 0.5
            terms.append((huber(float(z[i, k] - z[j, k])) - huber(float(r[i, 0] - r[j, 0])) - 0.9 * w2) ** 2)
    assert float(bisimulation_loss_code_form(z, r, mu, sigma, perm, 0.9)) == pytest.approx(sum(terms) / len(terms),
                                                                                            rel=1e-5)
    assert float(bisimulation_loss_code_form(z, r, mu, sigma, perm, 0.9)) != pytest.approx(
        float(bisimulation_loss(z, r, mu, sigma, perm, 0.9)), rel=1e-2)


def test_dbc_metric_form_picks_the_bisimulation_term_and_refuses_others(env, batch_data):
    modules = _modules(env)
    up = make_dbc_updater(modules, hidden=(16,), gamma=0.9, metric_form="code")
    loss = up.objectives[0].loss
    td = up.represent(batch_data.clone())
    torch.manual_seed(11)
    out = loss(td)
    torch.manual_seed(11)
    perm = torch.randperm(td.shape[0])
    z, a, r = td["embedding"], td["action"], td["next", "reward"]
    with torch.no_grad():
        mu, sigma, _ = loss.transition(torch.cat([z, a], -1))
        expected = 0.5 * bisimulation_loss_code_form(z, r, mu, sigma, perm, 0.9)
    torch.testing.assert_close(out["loss_bisimulation"].detach(), expected)
    with pytest.raises(ValueError, match="metric_form must be one of \\['code', 'paper'\\], got 'elementwise'"):
        make_dbc_updater(_modules(env), hidden=(16,), metric_form="elementwise")


def test_dbc_loss_terms_match_their_equations(env, batch_data):
    modules = _modules(env)
    up = make_dbc_updater(modules, hidden=(16,), gamma=0.9)
    loss = up.objectives[0].loss
    assert not up.representation.next_grad and loss.gamma == 0.9 and up.loss.value_estimator.gamma == 0.9
    td = up.represent(batch_data.clone())
    torch.manual_seed(11)
    out = loss(td)
    torch.manual_seed(11)
    perm = torch.randperm(td.shape[0])
    z, z_next, a, r = td["embedding"], td["next", "embedding"], td["action"], td["next", "reward"]
    with torch.no_grad():
        mu, sigma, _ = loss.transition(torch.cat([z, a], -1))
        nll = (0.5 * ((mu - z_next) / sigma) ** 2 + sigma.log()).mean()
        mse = ((loss.reward(mu) - r) ** 2).mean()
        bisim = 0.5 * bisimulation_loss(z, r, mu, sigma, perm, 0.9)
    torch.testing.assert_close(out["loss_transition"].detach(), nll)
    torch.testing.assert_close(out["loss_reward"].detach(), mse)
    torch.testing.assert_close(out["loss_bisimulation"].detach(), bisim)


def test_dbc_stop_gradients(env, batch_data):
    """The bisimulation term trains the encoder, not the transition model; nothing flows into z'."""
    modules = _modules(env)
    up = make_dbc_updater(modules, hidden=(16,))
    loss, enc = up.objectives[0].loss, list(modules.encoder.parameters())
    td = up.represent(batch_data.clone())
    assert not td["next", "embedding"].requires_grad
    loss(td)["loss_bisimulation"].backward()
    assert _grad_norm(enc) > 0 and _grad_norm(loss.transition.parameters()) == 0
    for p in [*enc, *loss.parameters()]:
        p.grad = None
    loss(up.represent(batch_data.clone()))["loss_transition"].backward()
    assert _grad_norm(enc) > 0 and _grad_norm(loss.transition.parameters()) > 0  # through z_t, DBC's input


def test_dbc_latent_distances_follow_the_bisimulation_metric(env, batch_data):
    """Minimising the loss brings ||z_i - z_j||_1 towards |r_i - r_j| + gamma W_2 (the diagnostics)."""
    modules = _modules(env)
    up = make_dbc_updater(modules, hidden=(32,), representation_lr=3e-3)
    objective = up.objectives[0]
    torch.manual_seed(0)
    gaps = []
    for _ in range(80):
        out = objective.loss(up.represent(batch_data.clone()))
        gaps.append(abs(float(out["latent_distance"] - out["bisimilarity"])))
        objective.optimizer.zero_grad()
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        objective.optimizer.step()
    assert sum(gaps[-10:]) / 10 < 0.5 * sum(gaps[:10]) / 10
